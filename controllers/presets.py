"""Named gain presets of the NVSC controller (SPEC 9).

``paper-table2`` keeps Table 2 literally (psi = gamma = 1000, K_eta = K_mu = 1000; K_C and
varrho, which the paper does not give, at 2). ``default`` (the defaults of :class:`NvscConfig`:
psi = 10, K_u = K_o = 300 I, K_C = 2 I, varrho = 2, K_eta = 0.1, eps = 0.5 I, boundary layer
phi = 30, m = 25) is the preset found by the grid sweep of ``docs/tuning-grid.md``
(``nvsc tune``, docs/tuning.md, scores it as trial 0 of a study): smooth input at the 10 ms
control period, the checkable theorem conditions (25) and (29) met, the paper's qualitative
claims reproduced.
"""

from __future__ import annotations

from controllers.nvsc import NvscConfig

PRESETS: dict[str, NvscConfig] = {
    "default": NvscConfig(),
    "paper-table2": NvscConfig(
        psi=1000.0,
        k_u=(1000.0, 1000.0, 1000.0),
        k_o=(1000.0, 1000.0, 1000.0),
        k_c=(2.0, 2.0, 2.0),
        varrho=2.0,
        k_eta=1000.0,
        eps=(0.5, 0.5, 0.5),
        boundary_layer=1.0,
    ),
}
