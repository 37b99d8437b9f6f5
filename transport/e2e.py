"""AUTOSAR-E2E-style protection: CRC-8 SAE J1850, a 4-bit alive counter, the state machine.

The CRC covers the 16-bit data ID (little-endian, not transmitted) and the protected bytes
but the CRC byte, so a frame that is valid for one vehicle is invalid for another. The
counter check follows E2E Profile 1: a repeated counter, one too far ahead, or the first
frame after a loss of communication (re-synchronisation); every period without a new frame
widens the accepted increment by one, as Profile 1's MaxDeltaCounter does, and after 14 of
them the next frame re-synchronises (a 4-bit counter cannot tell more apart).

:class:`StateMachine` is E2E_SM (AUTOSAR E2E protocol specification, E2E_SMCheck): NODATA,
INIT, VALID, INVALID, driven by a window of the last check results, with one reading taken
here: the first good frame in NODATA enters INIT *and* is counted there, so that with
``min_ok_init = 1`` it is usable at once, as the simulation's first command is.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass, field

from crccheck.crc import Crc8SaeJ1850

COUNTER_MOD = 16


def _table(poly: int) -> tuple[int, ...]:
    out = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        out.append(c)
    return tuple(out)


#: CRC-8 SAE J1850 by table: crccheck's bitwise loop took 16 us a frame, the largest share
#: of a frame's encoding (the tests check the table against crccheck).
_J1850 = _table(Crc8SaeJ1850._poly)


def crc8(data_id: int, payload_after_crc: bytes) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over data ID and payload."""
    t = _J1850
    c = t[0xFF ^ (data_id & 0xFF)]
    c = t[c ^ ((data_id >> 8) & 0xFF)]
    for b in payload_after_crc:
        c = t[c ^ b]
    return c ^ 0xFF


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
    missed: int = 0

    def check(self, counter: int) -> CounterStatus:
        """Check ``counter`` (0..15) and, if accepted, remember it."""
        if not 0 <= counter < COUNTER_MOD:
            raise ValueError(f"alive counter must be 0..15, got {counter}")
        if self.last is None:
            self.last, self.missed = counter, 0
            return CounterStatus.INITIAL
        delta = (counter - self.last) % COUNTER_MOD
        if delta == 0:
            return CounterStatus.REPEATED
        if delta > min(self.max_delta + self.missed, COUNTER_MOD - 2):
            # Profile 1 re-synchronises on the received counter: the next frame in sequence
            # after it is good again (the state machine decides when to trust the link).
            self.last, self.missed = counter, 0
            return CounterStatus.WRONG_SEQUENCE
        self.last, self.missed = counter, 0
        return CounterStatus.OK if delta == 1 else CounterStatus.OK_SOME_LOST

    def no_new_data(self) -> None:
        """A period passed without a frame in sequence: accept one more lost frame next time."""
        if self.last is not None:
            self.missed += 1
            if self.max_delta + self.missed >= COUNTER_MOD - 1:
                self.resync()

    def resync(self) -> None:
        """Forget the last counter (after a deadline timeout the next valid frame re-initialises)."""
        self.last, self.missed = None, 0


class CheckStatus(enum.Enum):
    """One check's result as the state machine counts it."""

    OK = "ok"  # CRC, counter (and MAC) good
    ERROR = "error"  # CRC, length, wrong sequence or MAC: counts against the link
    REPEATED = "repeated"  # neither (a duplicate)
    NO_NEW_DATA = "no_new_data"  # neither (a period without a frame, or only stale ones)


class SmState(enum.Enum):
    """E2E_SM states."""

    NODATA = "nodata"
    INIT = "init"
    VALID = "valid"
    INVALID = "invalid"


@dataclass(frozen=True)
class SmConfig:
    """Thresholds of :class:`StateMachine` (the ``[e2e]`` keys of a scenario)."""

    window_size: int = 3
    min_ok_init: int = 1
    max_error_init: int = 0
    min_ok_valid: int = 1
    max_error_valid: int = 1
    min_ok_invalid: int = 1
    max_error_invalid: int = 0


@dataclass
class StateMachine:
    """E2E_SM of one receiver: data may be used only while :attr:`state` is VALID."""

    cfg: SmConfig = field(default_factory=SmConfig)
    state: SmState = SmState.NODATA
    transitions: int = 0
    _window: deque[CheckStatus] = field(init=False)

    def __post_init__(self) -> None:
        self._window = deque(maxlen=self.cfg.window_size)

    def update(self, status: CheckStatus) -> SmState:
        """Add one check result; returns the new state."""
        c = self.cfg
        before = self.state
        if self.state is SmState.NODATA:
            if status in (CheckStatus.ERROR, CheckStatus.NO_NEW_DATA):
                return self.state
            self.state = SmState.INIT
        self._window.append(status)
        ok = self._window.count(CheckStatus.OK)  # enum members compare by identity
        err = self._window.count(CheckStatus.ERROR)
        if self.state is SmState.INIT:
            if err <= c.max_error_init and ok >= c.min_ok_init:
                self.state = SmState.VALID
            elif err > c.max_error_init:
                self.state = SmState.INVALID
        elif self.state is SmState.VALID:
            if not (err <= c.max_error_valid and ok >= c.min_ok_valid):
                self.state = SmState.INVALID
        elif err <= c.max_error_invalid and ok >= c.min_ok_invalid:
            self.state = SmState.VALID
        self.transitions += self.state is not before
        return self.state

    @property
    def valid(self) -> bool:
        """Whether the data may be used."""
        return self.state is SmState.VALID
