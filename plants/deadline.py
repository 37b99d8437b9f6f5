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

from nvsc.jit import njit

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
        n = len(self.u_last)
        seqs = np.full(n, seq, np.int64) if np.isscalar(seq) else np.asarray(seq, np.int64)
        out = np.empty(n)
        update(
            int(t_ns), np.asarray(received, np.bool_), np.asarray(u, np.float64), seqs,
            self.deadline_ns, ACTIONS.index(self.action), self.substitute, self.last_rx_ns,
            self.u_last, self.last_seq, self.timed_out, self.timeout_since_ns, out,
        )  # fmt: skip
        return out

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


@njit(cache=True)
def update(
    t_ns, received, u, seq, deadline_ns, action, substitute,
    last_rx_ns, u_last, last_seq, timed_out, timeout_since_ns, out,
):  # pragma: no cover - jitted  # fmt: skip
    """:meth:`DeadlineMonitor.update` on its arrays (updated in place); ``action`` is the
    index in :data:`ACTIONS`; the input to apply is written to ``out``. A whole-run kernel
    calls it directly."""
    for i in range(u_last.shape[0]):
        if received[i]:
            last_rx_ns[i] = t_ns
            u_last[i] = u[i]
            last_seq[i] = seq[i]
            timed_out[i] = False
            timeout_since_ns[i] = -1
        if t_ns - last_rx_ns[i] >= deadline_ns and not timed_out[i]:
            timed_out[i] = True
            timeout_since_ns[i] = t_ns
        # hold and fallback keep the last value (the fallback replaces it downstream).
        if timed_out[i] and action == 1:
            out[i] = 0.0
        elif timed_out[i] and action == 2:
            out[i] = substitute
        else:
            out[i] = u_last[i]
