"""The bus abstraction, in the manner of python-can's ``BusABC``, and the transport registry.

A transport moves raw frames ``(can_id, payload)``: CAN carries them as CAN frames, zenoh as
the same payload bytes under the key expressions of :mod:`transport.ids`. Frames are sent to
every other endpoint of the bus; an endpoint does not receive its own frames.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, ClassVar

from nvsc.registry import Registry
from transport import frames, secoc


@dataclass(frozen=True)
class RawFrame:
    """A received frame.

    Attributes
    ----------
    can_id
        11-bit identifier (zenoh: the identifier its key maps to).
    data
        Payload bytes.
    t_ns
        Receive time, ``time.monotonic_ns()`` of this host (ns).
    """

    can_id: int
    data: bytes
    t_ns: int


class Transport(ABC):
    """One endpoint of a bus. Use as a context manager; :meth:`close` is idempotent."""

    name: ClassVar[str]

    def __init__(self) -> None:
        self._closed = False
        #: Frames lost because the receive buffer was full (the oldest go first, as in a
        #: CAN controller's overrun; transports whose kernel drops silently report 0).
        self.rx_overruns = 0
        #: What arrived but was no classic 11-bit CAN frame (a datagram that does not unpack,
        #: an extended or out-of-range identifier, a remote or error frame, a payload over 8
        #: bytes, a foreign key): dropped here and counted, never a reason to stop receiving.
        self.rx_malformed = 0

    @abstractmethod
    def send(self, can_id: int, data: bytes) -> None:
        """Send one frame to every other endpoint."""

    @abstractmethod
    def recv(self, timeout_s: float | None = None) -> RawFrame | None:
        """The next received frame, or ``None`` after ``timeout_s`` seconds (``None``: block)."""

    @abstractmethod
    def _close(self) -> None:
        """Release the endpoint's resources (called once)."""

    def close(self) -> None:
        """Close the endpoint (idempotent)."""
        if not self._closed:
            self._closed = True
            self._close()

    #: Whether frames this endpoint does not read pile up without bound (python-can's
    #: virtual queues); a socket's buffer is bounded and drops the oldest instead.
    rx_unbounded: bool = False

    def fileno(self) -> int | None:
        """A file descriptor that becomes readable when a frame may have arrived, for a
        host that waits on many endpoints at once (``None``: none; see :meth:`set_waker`)."""
        return None

    def pending(self) -> bool:
        """Whether frames of this endpoint were read from the wire already and wait in its
        queue (an endpoint that shares a socket with others of its process): then
        :meth:`fileno` may not become readable for them, and a host must not wait on it."""
        return False

    def router_ids(self) -> list[str]:
        """The ids of the zenoh routers this endpoint's session is connected to (a run over
        several hosts places a node on its host by them); empty for other transports."""
        return []

    def set_waker(self, wake: Callable[[], None] | None) -> bool:
        """Call ``wake`` (from any thread) whenever a frame arrives; ``False`` if this
        transport cannot (its frames are then found by polling, or by :meth:`fileno`)."""
        return False

    def send_frame(self, frame: frames.Frame) -> None:
        """Encode ``frame`` with the DBC and send it."""
        self.send(*frames.encode(frame))

    def send_pair(
        self,
        state: frames.LeaderState | frames.VehicleState,
        status: frames.LeaderRef | frames.PlantStatus,
        key: bytes | None = None,
        tick: int = 0,
    ) -> None:
        """Send a state frame and the frame that E2E-protects it, in that order; with
        ``key``, then the pair's authenticator for ``tick`` (the full tick)."""
        (sid, sdata), (tid, tdata) = frames.encode_pair(state, status)
        self.send(sid, sdata)
        self.send(tid, tdata)
        if key is not None:
            source = getattr(state, "vehicle", 0)
            self.send_frame(secoc.authenticate_pair(key, source, tick, sdata, tdata))

    def __enter__(self) -> Transport:
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @staticmethod
    def now_ns() -> int:
        """The receive clock (ns)."""
        return time.monotonic_ns()


#: Transports by name; each factory takes keyword configuration.
TRANSPORTS: Registry[Callable[..., Transport]] = Registry("transport")


def open_transport(name: str, **config: Any) -> Transport:
    """Open an endpoint of the transport ``name`` (``can`` or ``zenoh``)."""
    from nvsc.errors import TransportError
    from transport import can_bus, zenoh_bus  # noqa: F401  (they register themselves)

    try:
        factory = TRANSPORTS[name]
    except KeyError as exc:
        raise TransportError(
            f"unknown transport {name!r}; known: {', '.join(sorted(TRANSPORTS))}"
        ) from exc
    return factory(**config)
