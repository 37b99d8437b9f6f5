"""Deadline monitoring of received commands (SPEC 6, Remark 4; AUTOSAR COM style).

The plant declares a timeout when no valid command arrived within ``deadline_ns`` of the
last one (or of start-up, the first timeout). On timeout it applies, by configuration:
``hold`` (the last valid input; AUTOSAR ``NONE``), ``zero`` (AUTOSAR ``REPLACE`` with
init value 0), ``substitute`` (a configured value) or ``fallback`` (the last value here;
:mod:`plants.actuation` replaces it with the on-board ACC). Before the deadline expires the last
value is applied, whatever the action. A fresh valid command ends the timeout.

Vectorised over vehicles; a bus plant node uses it with ``n = 1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

ACTIONS = ("hold", "zero", "substitute", "fallback")


@dataclass
class DeadlineMonitor:
    """State of the deadline monitors of ``n`` plants.

    Attributes
    ----------
    deadline_ns
        Deadline (ns).
    action
        ``hold``, ``zero`` or ``substitute``.
    substitute
        Input applied on timeout for ``substitute`` (m/s^2).
    last_rx_ns
        Time of the last accepted command (start-up time before the first one).
    u_last
        Last accepted command (m/s^2); the init value 0 before the first one.
    last_seq
        Counter of the last accepted command, -1 for none.
    timed_out
        Timeout flag (the plant's hold flag).
    timeout_since_ns
        When the current timeout was declared, -1 if none.
    """

    deadline_ns: int
    action: str
    substitute: float
    last_rx_ns: NDArray[np.int64]
    u_last: NDArray[np.float64]
    last_seq: NDArray[np.int64]
    timed_out: NDArray[np.bool_]
    timeout_since_ns: NDArray[np.int64]

    @classmethod
    def start(
        cls, n: int, t0_ns: int, deadline_ns: int, action: str, substitute: float = 0.0
    ) -> DeadlineMonitor:
        """Monitors at start-up time ``t0_ns`` with no command received yet."""
        if action not in ACTIONS:
            raise ValueError(f"unknown timeout action {action!r}")
        return cls(
            deadline_ns=int(deadline_ns),
            action=action,
            substitute=float(substitute),
            last_rx_ns=np.full(n, t0_ns, np.int64),
            u_last=np.zeros(n),
            last_seq=np.full(n, -1, np.int64),
            timed_out=np.zeros(n, np.bool_),
            timeout_since_ns=np.full(n, -1, np.int64),
        )

    def update(
        self,
        t_ns: int,
        received: NDArray[np.bool_],
        u: NDArray[np.float64],
        seq: NDArray[np.int64] | int,
    ) -> NDArray[np.float64]:
        """Take the commands received at ``t_ns`` and return the input to apply now.

        Parameters
        ----------
        t_ns
            Current time (ns).
        received
            Which plants received a valid command (n,).
        u
            The commands (m/s^2) (n,); ignored where not received.
        seq
            Their counters.
        """
        self.last_rx_ns[received] = t_ns
        self.u_last[received] = u[received]
        self.last_seq[received] = seq if np.isscalar(seq) else np.asarray(seq)[received]
        self.timed_out[received] = False
        self.timeout_since_ns[received] = -1
        late = (t_ns - self.last_rx_ns >= self.deadline_ns) & ~self.timed_out
        self.timed_out |= late
        self.timeout_since_ns[late] = t_ns
        return self.applied()

    def declare_timeout(self, t_ns: int, i: int, u_hold: float) -> None:
        """Treat plant ``i``'s link as timed out from ``t_ns`` on (an attacked link), with
        ``u_hold`` as the last trusted input (what ``hold`` and ``fallback`` keep)."""
        self.u_last[i] = u_hold
        if not self.timed_out[i]:
            self.timed_out[i] = True
            self.timeout_since_ns[i] = t_ns
        # The deadline counts from here: only a command accepted after it ends the timeout.
        self.last_rx_ns[i] = min(self.last_rx_ns[i], t_ns - self.deadline_ns)

    def applied(self) -> NDArray[np.float64]:
        """The input the plants apply now (m/s^2)."""
        if self.action in ("hold", "fallback"):  # the fallback replaces it downstream
            return self.u_last.copy()
        value = 0.0 if self.action == "zero" else self.substitute
        return np.where(self.timed_out, value, self.u_last)
