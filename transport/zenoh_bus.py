"""zenoh peers carrying the CAN payloads under the key expressions of :mod:`transport.ids`.

Multicast and gossip scouting are always off; endpoints are explicit (``tcp/127.0.0.1:PORT``
by default), so a session only ever talks to the peers or router it is told about.
"""

from __future__ import annotations

import functools
import json
import queue
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from nvsc.errors import TransportError
from transport import ids
from transport.base import TRANSPORTS, RawFrame, Transport

#: Default receive buffer of an endpoint (frames): about 2 s of a 5-follower run's traffic.
RX_CAPACITY = 8192


def peer_config(
    listen: list[str], connect: list[str], mode: str = "peer", path: str | None = None
) -> zenoh.Config:
    """A zenoh configuration with explicit endpoints.

    Without ``path`` scouting is disabled. A configuration file (``path``) is taken as it is
    (its scouting settings included), with ``mode`` and any endpoints given here on top.
    """
    if path is None:
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("scouting/gossip/enabled", "false")
    else:
        try:
            c = zenoh.Config.from_file(path)
        except (zenoh.ZError, OSError, ValueError) as exc:
            raise TransportError(f"{path}: not a readable zenoh configuration: {exc}") from exc
    c.insert_json5("mode", json.dumps(mode))
    if listen or path is None:
        c.insert_json5("listen/endpoints", json.dumps(listen))
    if connect or path is None:
        c.insert_json5("connect/endpoints", json.dumps(connect))
    return c


class SharedSession:
    """A zenoh session shared by several endpoints (e.g. both sides of the DoS proxy);
    closed when the last one closes."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._users = 0
        self._lock = threading.Lock()

    def acquire(self) -> zenoh.Session:
        with self._lock:
            self._users += 1
        return self.session

    def release(self) -> None:
        with self._lock:
            self._users -= 1
            last = self._users == 0
        if last:
            self.session.close()


def open_session(
    listen: list[str], connect: list[str], mode: str = "peer", path: str | None = None
) -> SharedSession:
    """Open a session (scouting off, explicit endpoints) that endpoints can share."""
    try:
        return SharedSession(zenoh.open(peer_config(listen, connect, mode, path)))
    except zenoh.ZError as exc:
        raise TransportError(f"cannot open zenoh session ({listen=}, {connect=}): {exc}") from exc


@functools.cache
def _suffixes() -> tuple[tuple[str, int], ...]:
    out = []
    for kind in ids.KINDS:
        for v in range(1, ids.MAX_VEHICLE + 1) if kind.per_vehicle else [0]:
            out.append((kind.zenoh_key.format(i=v), kind.can_id(v)))
    return tuple(out)


def _key_map(prefix: str) -> dict[str, int]:
    return {f"{prefix}/{k}": i for k, i in _suffixes()}


@TRANSPORTS.register("zenoh")
class ZenohTransport(Transport):
    """An endpoint in a zenoh key space.

    Parameters
    ----------
    prefix
        Key prefix of the run (and of the proxy side), e.g. ``nvsc/run42/plant``.
    listen, connect
        zenoh endpoints, e.g. ``["tcp/127.0.0.1:7447"]``.
    mode
        ``peer`` (default) or ``client`` (through a ``zenohd`` router).
    session
        A session shared with other endpoints (from :func:`open_session`); by default the
        endpoint opens its own.
    only
        Receive only these identifiers (one subscription per key); ``None``: everything
        under the prefix.
    rx_capacity
        Frames the receive buffer holds; when a reader falls behind, the oldest are
        dropped and counted in ``rx_overruns`` (a CAN socket's buffer is bounded too), so a
        stalled node's memory does not grow.
    """

    name = "zenoh"

    def __init__(
        self,
        prefix: str = "nvsc/default",
        listen: list[str] | None = None,
        connect: list[str] | None = None,
        mode: str = "peer",
        session: SharedSession | None = None,
        only: set[int] | None = None,
        rx_capacity: int = RX_CAPACITY,
        **unknown: Any,
    ) -> None:
        super().__init__()
        if unknown:
            raise TransportError(f"unknown zenoh setting(s): {', '.join(sorted(unknown))}")
        self.prefix = prefix.rstrip("/")
        self._keys = _key_map(self.prefix)
        self._ids = {v: k for k, v in self._keys.items()}
        if rx_capacity < 1:
            raise TransportError(f"rx_capacity must be >= 1, got {rx_capacity}")
        self._q: queue.SimpleQueue[RawFrame] = queue.SimpleQueue()
        self._wake: Callable[[], None] | None = None
        self._cap = rx_capacity
        self._shared = session or open_session(listen or [], connect or [], mode)
        self.session = self._shared.acquire()
        self._pubs: dict[int, Any] = {}
        keys = [f"{self.prefix}/**"] if only is None else [self._ids[i] for i in sorted(only)]
        self._subs = [
            self.session.declare_subscriber(
                k, self._on_sample, allowed_origin=zenoh.Locality.REMOTE
            )
            for k in keys
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        can_id = self._keys.get(key)
        if can_id is None:
            can_id = ids.parse_raw_key(self.prefix, key)
        payload = bytes(sample.payload.to_bytes())
        if can_id is None or not 0 <= can_id <= 0x7FF or len(payload) > 8:
            self.rx_malformed += 1
            return
        # zenoh calls back on one thread per subscription: the size check is approximate
        # by a frame or two, which is all a bound on memory needs.
        while self._q.qsize() >= self._cap:
            try:
                self._q.get_nowait()
            except queue.Empty:
                break
            self.rx_overruns += 1
        self._q.put(RawFrame(can_id, payload, self.now_ns()))
        wake = self._wake
        if wake is not None:
            wake()

    def router_ids(self) -> list[str]:
        try:
            return sorted(str(z) for z in self.session.info.routers_zid())
        except zenoh.ZError as exc:
            raise TransportError(f"cannot list the session's routers: {exc}") from exc

    def set_waker(self, wake: Callable[[], None] | None) -> bool:
        self._wake = wake
        return True

    def send(self, can_id: int, data: bytes) -> None:
        pub = self._pubs.get(can_id)
        if pub is None:
            key = self._ids.get(can_id)
            if key is None:  # not an nvsc frame: carried under can/<id>
                try:
                    key = ids.raw_key(self.prefix, can_id)
                except ValueError as exc:
                    raise TransportError(f"cannot send frame id {can_id:#x}: {exc}") from exc
            pub = self._pubs[can_id] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
            )
        pub.put(data)

    def recv(self, timeout_s: float | None = None) -> RawFrame | None:
        try:
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def _close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for p in self._pubs.values():
            p.undeclare()
        self._shared.release()
