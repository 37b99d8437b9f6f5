"""``python -m nvsc_cli``."""

from nvsc_cli.main import main

main()
