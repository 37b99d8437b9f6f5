"""CAN through python-can: ``virtual`` (one process), ``udp_multicast`` (processes on this
host), ``socketcan`` (real or vcan interfaces) and any other python-can interface by
configuration.

Network rule of this project: ``udp_multicast`` is only opened on an interface-local IPv6
group (``ff11::/16``) with ``hop_limit = 0``, so no frame leaves the machine.
"""

from __future__ import annotations

import collections
import ipaddress
import os
import queue
import select
import socket
import struct
import threading
import time
import uuid
from typing import Any

import can
import msgpack

from nvsc.errors import TransportError
from transport.base import TRANSPORTS, RawFrame, Transport

#: The udp_multicast groups a run may use: interface-local IPv6 multicast (transient).
INTERFACE_LOCAL = ipaddress.IPv6Network("ff11::/16")


def local_group_error(channel: str) -> str | None:
    """Why ``channel`` is not an interface-local IPv6 multicast group (``ff11::/16``), or
    ``None`` if it is one."""
    try:
        group = ipaddress.IPv6Address(channel)
    except ValueError as exc:
        return f"{channel!r} is not an interface-local IPv6 group (ff11::/16): {exc}"
    if group not in INTERFACE_LOCAL:
        return f"{channel!r} is not an interface-local IPv6 group (ff11::/16)"
    return None


def check_local_only(interface: str, channel: str, config: dict[str, Any]) -> None:
    """Refuse a ``udp_multicast`` configuration that could reach another host."""
    if interface != "udp_multicast":
        return
    why = local_group_error(channel)
    if why is not None:
        raise TransportError(f"udp_multicast channel {why}")
    if config.get("hop_limit", 1) != 0:
        raise TransportError("udp_multicast needs hop_limit=0 (frames must stay on this host)")


class _Message(can.Message):
    """A :class:`can.Message` whose deep copy is a plain copy with its own payload.

    python-can's ``virtual`` bus deep-copies every frame once per receiver; the generic
    ``deepcopy`` of the payload (a ``bytearray`` through ``__reduce_ex__``) made that 37 us a
    copy under the profiler, a fifth of a 5-follower virtual-bus run's time, so it could not
    hold real time. The copy made here is equal field by field.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> can.Message:
        c = can.Message.__new__(can.Message)
        c.timestamp, c.arbitration_id, c.is_extended_id = (self.timestamp, self.arbitration_id,
                                                           self.is_extended_id)  # fmt: skip
        c.is_remote_frame, c.is_error_frame, c.channel = (self.is_remote_frame,
                                                          self.is_error_frame, self.channel)  # fmt: skip
        c.dlc, c.data, c.is_fd, c.is_rx = self.dlc, bytearray(self.data), self.is_fd, self.is_rx
        c.bitrate_switch, c.error_state_indicator = (self.bitrate_switch,
                                                     self.error_state_indicator)  # fmt: skip
        return c


#: ``SO_TIMESTAMPNS`` (Linux; python-can's udp_multicast sets it) and its ``struct timespec``.
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@ll")

#: python-can interfaces whose filters are applied in Python after a frame was received.
SOFTWARE_FILTERED = frozenset({"virtual", "udp_multicast"})
#: Frames of other traffic a receive discards after its timeout before it gives up (a
#: poll drains what is queued, but a flood must not hold it for ever).
MAX_DISCARD = 256
#: The same for a poll (timeout 0): a poller that gives up with frames queued would take the
#: queue for empty until its next deadline.
MAX_DISCARD_POLL = 4096


#: Frames an endpoint's queue holds for it (read from a shared socket on behalf of all its
#: endpoints) before the oldest is dropped and counted as an overrun, as a socket's buffer
#: would.
INBOX_FRAMES = 4096
#: Datagrams one read of a shared socket takes at most (the rest wait for the next read).
DRAIN_BATCH = 64


class _SharedUdp:
    """One udp_multicast socket of this process, read once for every endpoint on it.

    The endpoints of one process on one channel (a host's controllers, each listening to its
    predecessor's and the leader's channels) would otherwise each get a copy of every
    datagram from the kernel and read it, most of them to drop it. Here a datagram is read
    and unpacked once and handed to each endpoint that takes it (its own filters, echo tag,
    identifier map, queue and counters), as python-can's virtual bus hands a frame to each of
    its endpoints.
    """

    def __init__(self, bus: can.BusABC, sock: socket.socket, dest: Any, bufsize: int,
                 stamp: int) -> None:  # fmt: skip
        self.bus, self.sock, self.dest, self.bufsize, self.stamp = bus, sock, dest, bufsize, stamp
        self.members: list[CanTransport] = []
        self.lock = threading.Lock()

    def drain(self) -> int:
        """Read what the socket holds (at most :data:`DRAIN_BATCH` datagrams) into the
        members' queues; the number of datagrams read."""
        sock, bufsize, stamp = self.sock, self.bufsize, self.stamp
        for n in range(DRAIN_BATCH):
            try:
                if stamp:
                    dgram, anc, _, _ = sock.recvmsg(bufsize, stamp, socket.MSG_DONTWAIT)
                else:
                    dgram, anc = sock.recv(bufsize, socket.MSG_DONTWAIT), []
            except BlockingIOError:
                return n
            except OSError as exc:
                raise TransportError(f"CAN receive failed: {exc}") from exc
            now = time.monotonic_ns()
            if anc:
                level, kind, ts = anc[0]
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(ts) == 16:
                    sec, ns = _TIMESPEC.unpack(ts)
                    # Wall clock to this host's monotonic one; never later than now.
                    now = min(now, now - (time.time_ns() - (sec * 1_000_000_000 + ns)))
            try:
                d = msgpack.unpackb(dgram, raw=False)
                aid, data = d["arbitration_id"], d["data"]
                ok = (isinstance(aid, int) and isinstance(data, bytes) and 0 <= aid <= 0x7FF
                      and len(data) <= 8 and d.get("dlc", len(data)) == len(data)
                      and not (d.get("is_extended_id") or d.get("is_remote_frame")
                               or d.get("is_error_frame") or d.get("is_fd")))  # fmt: skip
            except (ValueError, TypeError, KeyError, AttributeError, msgpack.UnpackException):
                # a datagram that does not unpack to a frame: foreign, counted, dropped
                ok = False
            if not ok:
                for m in self.members:
                    m.rx_malformed += 1
                continue
            tag = d.get("channel")
            for m in self.members:
                if tag != m._tag and (m._filters is None or aid in m._filters):
                    own = m._own_id(aid)
                    if own is not None:
                        box = m._inbox
                        if len(box) >= INBOX_FRAMES:
                            box.popleft()
                            m.rx_overruns += 1
                        box.append(RawFrame(own, data, now))
        return DRAIN_BATCH


#: This process's shared udp_multicast sockets, by what python-can opened them with (a
#: forked child starts with none of its parent's).
_SHARED: dict[tuple[Any, ...], _SharedUdp] = {}
_SHARED_LOCK = threading.Lock()
os.register_at_fork(after_in_child=_SHARED.clear)


def _shared_key(channel: str, config: dict[str, Any]) -> tuple[Any, ...]:
    return (channel, *sorted((k, repr(v)) for k, v in config.items()))


@TRANSPORTS.register("can")
class CanTransport(Transport):
    """An endpoint on a python-can bus.

    Parameters
    ----------
    interface
        python-can interface name (``virtual``, ``udp_multicast``, ``socketcan``, ...).
    channel
        Its channel (virtual: a bus name; udp_multicast: an ``ff11::`` group; socketcan:
        ``can0``/``vcan0``).
    id_map
        nvsc identifier -> identifier on the wire, for the frames a ``bus.dbc`` override
        moves (:func:`transport.dbcmap.read_id_map`). Callers keep speaking nvsc's
        identifiers (``can_filters`` too): this endpoint translates both ways, and a frame
        on an nvsc identifier that the map moved elsewhere is other traffic, not delivered.
    **config
        Passed to :class:`can.Bus` (e.g. ``port``, ``hop_limit``, ``bitrate``).
    """

    name = "can"

    def __init__(
        self,
        interface: str = "virtual",
        channel: str = "nvsc",
        id_map: dict[int, int] | None = None,
        **config: Any,
    ) -> None:
        super().__init__()
        check_local_only(interface, channel, config)
        config.setdefault("receive_own_messages", False)
        self._to_wire = dict(id_map or {})
        self._from_wire = {w: i for i, w in self._to_wire.items()}
        if len(self._from_wire) != len(self._to_wire) or not all(
            0 <= w <= 0x7FF for w in self._from_wire
        ):
            raise TransportError(f"id_map is not one-to-one on 11-bit identifiers: {id_map}")
        filters = config.get("can_filters")
        if filters and self._to_wire:
            config["can_filters"] = [
                f | {"can_id": self._to_wire.get(f["can_id"], f["can_id"])} for f in filters
            ]
        # Interfaces that filter in software anyway (after unpacking) get the filters here
        # only: python-can's ``recv(0)`` returns ``None`` on a frame its filter rejects, with
        # more frames still queued, so a polling receiver would fall behind its queue.
        sw_filters = config.get("can_filters")
        if interface in SOFTWARE_FILTERED:
            config.pop("can_filters", None)
        self._inbox: collections.deque[RawFrame] = collections.deque()
        self._shared: _SharedUdp | None = None
        if interface == "udp_multicast":
            with _SHARED_LOCK:
                key = _shared_key(channel, config)
                self._shared = _SHARED.get(key)
                if self._shared is None:
                    self._shared = self._open_shared(channel, config)
                    if self._shared is not None:
                        _SHARED[key] = self._shared
                if self._shared is not None:
                    self.bus = self._shared.bus
        if self._shared is None:
            self.bus = self._open_bus(interface, channel, config)
        self.interface = interface
        # python-can's virtual bus is a queue per endpoint: read it directly (its generic
        # ``recv`` costs 7 us a frame, and every endpoint of a virtual channel receives, and
        # must drop, every frame of it).
        vq = getattr(self.bus, "queue", None) if interface == "virtual" else None
        self._vq: queue.Queue[can.Message] | None = vq if isinstance(vq, queue.Queue) else None
        self.rx_unbounded = interface == "virtual"
        # Software filtering of udp_multicast/virtual happens in python-can after the
        # unpacking; a set lookup here is as cheap and covers interfaces that ignore filters.
        self._filters = None if not sw_filters else {f["can_id"] for f in sw_filters}  # wire ids
        # udp_multicast loops every frame back to its sender (python-can does not implement
        # receive_own_messages=False there); the packed message carries its channel field,
        # so each endpoint tags what it sends and drops its own echoes.
        self._tag = f"nvsc-{uuid.uuid4().hex}" if interface == "udp_multicast" else None
        # udp_multicast: frames are read and written on python-can's socket directly
        # (:meth:`_open_shared`), one socket for this process's endpoints on the channel.
        self._udp: tuple[socket.socket, Any, int] | None = None
        if self._shared is not None:
            sh = self._shared
            self._udp = (sh.sock, sh.dest, sh.bufsize)
            with sh.lock:  # last: a drain on another thread may hand it frames from now on
                sh.members.append(self)

    @staticmethod
    def _open_bus(interface: str, channel: str, config: dict[str, Any]) -> can.BusABC:
        try:
            return can.Bus(interface=interface, channel=channel, **config)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise TransportError(
                f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}"
            ) from exc

    @classmethod
    def _open_shared(cls, channel: str, config: dict[str, Any]) -> _SharedUdp | None:
        """python-can's udp_multicast bus on ``channel``, read on its socket directly, in its
        wire format (a msgpack map of can.Message's fields): its generic path (select,
        recvmsg, unpack, can.Message with checks, BusABC.recv) cost 35 us a frame here, this
        one a third of that. ``None`` where python-can's internals are not as expected (its
        own path is then used, an endpoint per bus)."""
        bus = cls._open_bus("udp_multicast", channel, config)
        mc = getattr(bus, "_multicast", None)
        sock = getattr(mc, "_socket", None)
        dest = getattr(mc, "_send_destination", None)
        if not (isinstance(sock, socket.socket) and dest):
            bus.shutdown()
            return None
        # The kernel's receive time of each datagram (SO_TIMESTAMPNS, which python-can turns
        # on): a frame's arrival, however late a busy node reads it (the DoS proxy judges a
        # frame by it, the latency figures start from it).
        stamp = 0
        if getattr(mc, "timestamp_nanosecond", False):
            stamp = int(getattr(mc, "received_ancillary_buffer_size", 0))
        return _SharedUdp(bus, sock, dest, int(getattr(mc, "max_buffer", 4096)), stamp)

    def pending(self) -> bool:
        return bool(self._inbox)

    def send(self, can_id: int, data: bytes) -> None:
        wire = self._to_wire.get(can_id, can_id) if self._to_wire else can_id
        if self._udp is not None:
            sock, dest, _ = self._udp
            packed = msgpack.packb(
                {"timestamp": 0.0, "arbitration_id": wire, "is_extended_id": False,
                 "is_remote_frame": False, "is_error_frame": False, "channel": self._tag,
                 "dlc": len(data), "data": bytes(data), "is_fd": False, "bitrate_switch": False,
                 "error_state_indicator": False}, use_bin_type=True,
            )  # fmt: skip
            try:
                sock.sendto(packed, dest)
            except OSError as exc:
                raise TransportError(f"CAN send of 0x{can_id:03X} failed: {exc}") from exc
            return
        msg = _Message(arbitration_id=wire, data=data, is_extended_id=False, channel=self._tag)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise TransportError(f"CAN send of 0x{can_id:03X} failed: {exc}") from exc

    def recv(self, timeout_s: float | None = None) -> RawFrame | None:
        if self._udp is not None:
            return self._recv_udp(timeout_s)
        if timeout_s == 0.0 and self._vq is not None and not self._vq.queue:
            # A poll of an empty virtual endpoint (a host polls every waiting node's, every
            # pass): the queue's deque says so without its lock.
            return None
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        discarded = 0
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if left == 0.0 and discarded > (MAX_DISCARD if timeout_s else MAX_DISCARD_POLL):
                return None
            try:
                msg = self._next(left)
            except can.CanOperationError as exc:
                # python-can raises this for a datagram it cannot unpack (anyone on the group
                # can send one: a single foreign datagram once stopped every plant); a failed
                # socket has an OSError behind it and is a real failure.
                if exc.__cause__ is None or isinstance(exc.__cause__, OSError):
                    raise TransportError(f"CAN receive failed: {exc}") from exc
                self.rx_malformed += 1
                discarded += 1
                continue
            if msg is None:
                return None
            if (
                msg.is_extended_id
                or msg.is_fd  # nvsc speaks classic CAN; python-can's udp_multicast takes FD
                or msg.is_remote_frame
                or msg.is_error_frame
                or not 0 <= msg.arbitration_id <= 0x7FF
                or len(msg.data) > 8
            ):
                self.rx_malformed += 1
            elif (self._tag is None or msg.channel != self._tag) and (
                self._filters is None or msg.arbitration_id in self._filters
            ):
                own = self._own_id(msg.arbitration_id)
                if own is not None:
                    return RawFrame(own, bytes(msg.data), self._arrival_ns(msg))
            # Not for this endpoint: the next queued frame may be, even past the timeout.
            discarded += 1

    def _own_id(self, wire: int) -> int | None:
        """nvsc's identifier of a frame received at ``wire``; ``None`` for other traffic on
        an identifier the map moved elsewhere."""
        if not self._to_wire:
            return wire
        own = self._from_wire.get(wire)
        if own is not None:
            return own
        return None if wire in self._to_wire else wire

    def _recv_udp(self, timeout_s: float | None) -> RawFrame | None:
        """:meth:`recv` on the shared udp_multicast socket, with the checks python-can's
        ``unpack_message(check=True)`` makes of what nvsc accepts (a classic 11-bit frame)."""
        sh = self._shared
        assert sh is not None
        box = self._inbox
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if box:
                return box.popleft()
            with sh.lock:
                read = sh.drain()
            if box:
                return box.popleft()
            if read == DRAIN_BATCH:
                continue  # more queued: none of these was this endpoint's
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None
            try:
                select.select([sh.sock], [], [], left)
            except InterruptedError:
                pass
            except (OSError, ValueError) as exc:
                raise TransportError(f"CAN receive failed: {exc}") from exc

    def fileno(self) -> int | None:
        if self._vq is not None:
            return None
        try:
            fd = self.bus.fileno()
        except NotImplementedError:
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None

    def _next(self, left: float | None) -> can.Message | None:
        if self._vq is None:
            return self.bus.recv(left)
        try:
            return self._vq.get_nowait() if left == 0.0 else self._vq.get(timeout=left)
        except queue.Empty:
            return None

    def _arrival_ns(self, msg: can.Message) -> int:
        """When ``msg`` reached this endpoint (monotonic ns). python-can's ``virtual`` bus
        stamps a frame with ``time.time()`` as it puts it in every receiver's queue: that is
        its arrival, however late the receiver reads it (nodes that share a thread read in
        turn). Other interfaces: the time it is read here."""
        now = time.monotonic_ns()
        if self.interface != "virtual" or not msg.timestamp:
            return now
        return min(now, now - (time.time_ns() - round(msg.timestamp * 1e9)))

    def _close(self) -> None:
        sh = self._shared
        if sh is None:
            self.bus.shutdown()
            return
        with _SHARED_LOCK, sh.lock:
            if self in sh.members:
                sh.members.remove(self)
            if sh.members:
                return  # the other endpoints on the socket keep it
            for k, v in list(_SHARED.items()):
                if v is sh:
                    del _SHARED[k]
        sh.bus.shutdown()
