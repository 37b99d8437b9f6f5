"""Independent, reproducible random streams derived from one scenario seed.

Each consumer gets its own stream ``(kind, index)``, so a bus node that owns vehicle ``i``
draws exactly what the in-process simulation draws for vehicle ``i``.
"""

from __future__ import annotations

import numpy as np

STREAM_DISTURBANCE = 1
STREAM_DOS = 2
STREAM_KILLS = 3
STREAM_RADAR = 4
STREAM_FAULTS = 7  # the DoS proxy's [[faults]] (jitter, corrupted bits, forgeries)


def stream(seed: int, kind: int, index: int) -> np.random.Generator:
    """The generator of stream ``(kind, index)`` under ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(kind, index)))
