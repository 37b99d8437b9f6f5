"""Transports (CAN through python-can, zenoh) behind one abstract bus; see issue 3.

Nothing here yet: the in-process simulation of ``nvsc simulate`` does not use a bus.
"""
