"""Name registry of plant models."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from nvsc.registry import Registry

PLANTS: Registry[Callable[..., Any]] = Registry("plant")


def register_plant(name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register a plant factory under ``name`` (decorator)."""
    return PLANTS.register(name)
