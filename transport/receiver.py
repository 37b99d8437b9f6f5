"""The plant side of a command link: E2E check, counting of invalid frames, deadline monitor.

Every received frame for this vehicle's command identifier is checked in order: length,
CRC over the data ID (:class:`~transport.frames.CrcError`), then the alive counter. Only a
frame that passes all three can be applied; every other one is counted by reason and dropped.
At each plant period :meth:`CommandReceiver.tick` feeds the newest accepted command to the
:class:`~plants.deadline.DeadlineMonitor` (the same logic as the simulation's) and returns
the input to apply. After a deadline timeout the counter check re-synchronises on the next
valid frame, as E2E does after a loss of communication.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nvsc.errors import FrameError
from plants.deadline import DeadlineMonitor
from transport import frames, ids, quant
from transport.base import RawFrame
from transport.e2e import CounterCheck, CounterStatus


@dataclass
class ReceiverCounts:
    """Frames seen by one command receiver, by outcome."""

    accepted: int = 0
    crc: int = 0
    length: int = 0
    repeated: int = 0
    wrong_sequence: int = 0
    stale: int = 0

    @property
    def invalid(self) -> int:
        """Frames rejected as corrupted, truncated, repeated or out of sequence.

        ``stale`` frames (a valid command for another tick: late, or replayed) are counted
        apart: they are never applied, but a late one is a loss, not an attack.
        """
        return self.crc + self.length + self.repeated + self.wrong_sequence


@dataclass
class CommandReceiver:
    """Receiver of vehicle ``vehicle``'s commands.

    Parameters
    ----------
    vehicle
        Follower number (1-based).
    monitor
        A one-plant deadline monitor (``DeadlineMonitor.start(1, ...)``).
    max_delta
        Largest accepted alive-counter increment.
    """

    vehicle: int
    monitor: DeadlineMonitor
    max_delta: int = 3
    counts: ReceiverCounts = field(default_factory=ReceiverCounts)
    _counter: CounterCheck = field(init=False)
    _pending: frames.Command | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self._counter = CounterCheck(self.max_delta)
        self.can_id = ids.COMMAND.can_id(self.vehicle)

    def on_frame(self, raw: RawFrame, expect_seq: int | None = None) -> frames.Command | None:
        """Check one received frame; returns the command if it may be applied.

        ``expect_seq`` (the plant's current tick mod 65536) makes a valid command for an
        earlier tick count as ``stale``: it arrived past its deadline (or was replayed) and
        is treated as lost.
        """
        if raw.can_id != self.can_id:
            return None
        try:
            cmd = frames.decode(raw.can_id, raw.data)
        except frames.CrcError:
            self.counts.crc += 1
            return None
        except FrameError:
            self.counts.length += 1
            return None
        assert isinstance(cmd, frames.Command)
        # Freshness before the counter: a replayed or late frame must not move the counter,
        # or it could make the next genuine frame look out of sequence.
        if expect_seq is not None and cmd.seq != expect_seq % 65536:
            self.counts.stale += 1
            return None
        status = self._counter.check(cmd.alive)
        if status is CounterStatus.REPEATED:
            self.counts.repeated += 1
            return None
        if status is CounterStatus.WRONG_SEQUENCE:
            self.counts.wrong_sequence += 1
            return None
        self.counts.accepted += 1
        self._pending = cmd
        return cmd

    def tick(self, t_ns: int) -> float:
        """Apply the newest accepted command (if any) at ``t_ns``; returns the input (m/s^2)."""
        cmd = self._pending
        self._pending = None
        was_timed_out = bool(self.monitor.timed_out[0])
        if cmd is None:
            out = self.monitor.update(t_ns, np.zeros(1, np.bool_), np.zeros(1), 0)
        else:
            out = self.monitor.update(t_ns, np.ones(1, np.bool_), np.array([cmd.u_mps2]), cmd.seq)
        if self.monitor.timed_out[0] and not was_timed_out:
            self._counter.resync()
        return float(out[0])

    def status(self, tick: int = 0, u_applied: float | None = None) -> frames.PlantStatus:
        """The plant's status frame for the state of ``tick``.

        ``u_applied`` is the input applied over the period that ended at ``tick`` (m/s^2);
        by default the value the monitor applies now.
        """
        seq = int(self.monitor.last_seq[0])
        u = float(self.monitor.applied()[0]) if u_applied is None else float(u_applied)
        return frames.PlantStatus(
            self.vehicle,
            bool(self.monitor.timed_out[0]),
            seq % 65536 if seq >= 0 else 0,
            float(np.clip(u, *quant.APPLIED_LIMITS)),
            self.counts.invalid % 256,
            tick=tick % 65536,
            valid=seq >= 0,
        )
