"""Vehicle and leader models: pure math, no I/O.

- :mod:`plants.vehicle`: the heterogeneous CAV follower of SPEC 1 with the Table 1
  resistance nonlinearity, integrated with fixed-step RK4.
- :mod:`plants.leader`: the leader command generator of SPEC 2 and its driving profiles.
- :mod:`plants.disturbance`: bounded, seeded disturbances ``w_i(t)``.
"""

from plants.registry import PLANTS, register_plant

__all__ = ["PLANTS", "register_plant"]
