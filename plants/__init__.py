"""Vehicle and leader models: pure math, no I/O.

- :mod:`plants.vehicle`: the heterogeneous CAV follower of SPEC 1 with the Table 1
  resistance nonlinearity, integrated with fixed-step RK4.
- :mod:`plants.leader`: the leader command generator of SPEC 2 and its driving profiles.
- :mod:`plants.disturbance`: bounded, seeded disturbances ``w_i(t)``.
- :mod:`plants.deadline`: deadline monitoring of received commands (hold, zero, substitute).
- :mod:`plants.actuation`: what a plant applies after it: the on-board fallback ACC with its
  radar model, actuator limits.
"""

from plants.registry import PLANTS, register_plant

__all__ = ["PLANTS", "register_plant"]
