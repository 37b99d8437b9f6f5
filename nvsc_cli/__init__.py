"""The ``nvsc`` command line: parses, wires, prints. No math here."""
