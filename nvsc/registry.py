"""Registries by name (plants, controllers, topologies, leader profiles), as gymnasium does.

A :class:`Registry` is a read-mostly ``dict`` whose :meth:`register` decorator refuses a name
registered twice.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T", bound=Callable[..., object])


class Registry(dict[str, T]):
    """Named factories of one kind.

    Parameters
    ----------
    kind
        What is registered (for messages), e.g. ``"topology"``.
    """

    def __init__(self, kind: str) -> None:
        super().__init__()
        self.kind = kind

    def register(self, name: str) -> Callable[[T], T]:
        """Decorator: register the factory under ``name``."""

        def deco(factory: T) -> T:
            if name in self:
                raise ValueError(f"{self.kind} {name!r} registered twice")
            self[name] = factory
            return factory

        return deco
