"""nvsc core: topology, DoS schedules, the closed-loop simulation, metrics and MCAP logs.

The control laws live in :mod:`controllers`, the vehicle and leader models in :mod:`plants`,
scenario files in :mod:`scenarios`; this package wires them into a run.
"""

__version__ = "0.1.0"
