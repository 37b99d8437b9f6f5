"""AUTOSAR-E2E-style protection of commands: CRC-8 SAE J1850 and a 4-bit alive counter.

The CRC covers the 16-bit data ID (little-endian, not transmitted) and the payload after the
CRC byte, so a frame that is valid for one vehicle is invalid for another. The counter check
follows E2E Profile 1's states: a repeated counter, one too far ahead, or the first frame
after a loss of communication (re-synchronisation).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from crccheck.crc import Crc8SaeJ1850

COUNTER_MOD = 16


def crc8(data_id: int, payload_after_crc: bytes) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over data ID and payload."""
    return int(Crc8SaeJ1850.calc(data_id.to_bytes(2, "little") + payload_after_crc))


class CounterStatus(enum.Enum):
    """Result of the alive-counter check of one CRC-valid frame."""

    INITIAL = "initial"  # first frame, or first after a timeout: accepted, resynchronised
    OK = "ok"  # counter advanced by 1
    OK_SOME_LOST = "ok_some_lost"  # advanced by 2..max_delta: accepted
    REPEATED = "repeated"  # same counter: rejected (replay or duplicate)
    WRONG_SEQUENCE = "wrong_sequence"  # advanced by more than max_delta: rejected

    @property
    def accepted(self) -> bool:
        """Whether a frame with this status may be applied."""
        return self in (CounterStatus.INITIAL, CounterStatus.OK, CounterStatus.OK_SOME_LOST)


@dataclass
class CounterCheck:
    """Alive-counter state of one receiver.

    Parameters
    ----------
    max_delta
        Largest accepted counter increment (E2E ``MaxDeltaCounter``), 1..14.
    """

    max_delta: int = 3
    last: int | None = None

    def check(self, counter: int) -> CounterStatus:
        """Check ``counter`` (0..15) and, if accepted, remember it."""
        if not 0 <= counter < COUNTER_MOD:
            raise ValueError(f"alive counter must be 0..15, got {counter}")
        if self.last is None:
            self.last = counter
            return CounterStatus.INITIAL
        delta = (counter - self.last) % COUNTER_MOD
        if delta == 0:
            return CounterStatus.REPEATED
        if delta > self.max_delta:
            return CounterStatus.WRONG_SEQUENCE
        self.last = counter
        return CounterStatus.OK if delta == 1 else CounterStatus.OK_SOME_LOST

    def resync(self) -> None:
        """Forget the last counter (after a deadline timeout the next valid frame re-initialises)."""
        self.last = None
