"""Control laws: pure math, no I/O, no clocks.

- :mod:`controllers.nvsc`: the neural-variable-structure consensus controller of SPEC 5-6
  (with the ``zim`` and ``linear`` baselines as configurations of the same implementation).
"""

from controllers.nvsc import (
    CONTROLLERS,
    NvscConfig,
    NvscController,
    NvscDesign,
    NvscState,
    TickInputs,
    TickOutputs,
    design,
    neighbour_sums,
)

__all__ = [
    "CONTROLLERS",
    "NvscConfig",
    "NvscController",
    "NvscDesign",
    "NvscState",
    "TickInputs",
    "TickOutputs",
    "design",
    "neighbour_sums",
]
