"""Name registry of plant models, in the manner of gymnasium's ``register``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

PLANTS: dict[str, Callable[..., Any]] = {}


def register_plant(name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register a plant factory under ``name`` (decorator)."""

    def deco(factory: Callable[..., Any]) -> Callable[..., Any]:
        if name in PLANTS:
            raise ValueError(f"plant {name!r} registered twice")
        PLANTS[name] = factory
        return factory

    return deco
