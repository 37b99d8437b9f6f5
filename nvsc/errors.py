"""The one exception hierarchy of the project, rooted at :class:`NvscError`.

The CLI turns every :class:`NvscError` into a single line on stderr and exit code 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

#: Exit status of a run whose state left physical bounds (``nvsc simulate``, ``nvsc run``) and
#: of a plant node that stopped there (the supervisor then stops the whole run).
EXIT_DIVERGED = 4
#: A bus run in which a node died (or whose journals lost records).
EXIT_NODE_DIED = 1
#: A bus run whose misses or skipped ticks show the machine did not keep up
#: (``bus.max_miss_rate``).
EXIT_OVERRUN = 3
#: A run stopped by Ctrl-C or SIGTERM.
EXIT_INTERRUPTED = 130


class NvscError(Exception):
    """Base of every error nvsc raises on purpose."""


class ConfigError(NvscError):
    """A scenario file, an override or an environment variable is invalid.

    Parameters
    ----------
    source
        Where the bad value came from: a file path, ``--set`` or an ``NVSC_*`` variable.
    key
        Dotted key at fault, e.g. ``controller.k_u``; empty when the whole source is bad.
    message
        What is wrong, in a few words.
    """

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source = source
        self.key = key
        self.message = message
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {message}")


class TopologyError(NvscError):
    """The communication graph cannot be used (e.g. no spanning tree rooted at the leader)."""


class DesignError(NvscError):
    """A controller cannot be designed for the given gains (e.g. its Riccati equation has no
    finite solution)."""


class ScheduleError(NvscError):
    """A DoS schedule is malformed (overlapping windows, negative durations, ...)."""


class SimulationError(NvscError):
    """The simulation cannot proceed (non-finite state, solver failure, ...)."""


class LogError(NvscError):
    """An MCAP log is missing, truncated, foreign or unreadable."""


class FrameError(NvscError):
    """A bus frame cannot be encoded or decoded (unknown id, wrong length, CRC, range)."""


class TransportError(NvscError):
    """A transport cannot be opened or used as configured (or would leave the machine)."""
