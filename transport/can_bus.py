"""CAN through python-can: ``virtual`` (one process), ``udp_multicast`` (processes on this
host), ``socketcan`` (real or vcan interfaces) and any other python-can interface by
configuration.

Network rule of this project: ``udp_multicast`` is only opened on an interface-local IPv6
group (``ff11::/16``) with ``hop_limit = 0``, so no frame leaves the machine.
"""

from __future__ import annotations

import time
import uuid
from typing import Any

import can

from nvsc.errors import TransportError
from transport.base import TRANSPORTS, RawFrame, Transport


def check_local_only(interface: str, channel: str, config: dict[str, Any]) -> None:
    """Refuse a ``udp_multicast`` configuration that could reach another host."""
    if interface != "udp_multicast":
        return
    if not channel.lower().startswith("ff11:"):
        raise TransportError(
            f"udp_multicast channel {channel!r} is not an interface-local IPv6 group (ff11::/16)"
        )
    if config.get("hop_limit", 1) != 0:
        raise TransportError("udp_multicast needs hop_limit=0 (frames must stay on this host)")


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
        try:
            self.bus = can.Bus(interface=interface, channel=channel, **config)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise TransportError(
                f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}"
            ) from exc
        self.interface = interface
        # Software filtering of udp_multicast/virtual happens in python-can after the
        # unpacking; a set lookup here is as cheap and covers interfaces that ignore filters.
        filters = config.get("can_filters")
        self._filters = None if not filters else {f["can_id"] for f in filters}  # wire ids
        # udp_multicast loops every frame back to its sender (python-can does not implement
        # receive_own_messages=False there); the packed message carries its channel field,
        # so each endpoint tags what it sends and drops its own echoes.
        self._tag = f"nvsc-{uuid.uuid4().hex}" if interface == "udp_multicast" else None

    def send(self, can_id: int, data: bytes) -> None:
        wire = self._to_wire.get(can_id, can_id) if self._to_wire else can_id
        msg = can.Message(arbitration_id=wire, data=data, is_extended_id=False, channel=self._tag)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise TransportError(f"CAN send of 0x{can_id:03X} failed: {exc}") from exc

    def recv(self, timeout_s: float | None = None) -> RawFrame | None:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                msg = self.bus.recv(left)
            except can.CanOperationError as exc:
                # python-can raises this for a datagram it cannot unpack (anyone on the group
                # can send one: a single foreign datagram once stopped every plant); a failed
                # socket has an OSError behind it and is a real failure.
                if exc.__cause__ is None or isinstance(exc.__cause__, OSError):
                    raise TransportError(f"CAN receive failed: {exc}") from exc
                self.rx_malformed += 1
                if deadline is not None and time.monotonic() >= deadline:
                    return None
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
                can_id = msg.arbitration_id
                if not self._to_wire:
                    return RawFrame(can_id, bytes(msg.data), self.now_ns())
                own = self._from_wire.get(can_id)
                if own is not None:
                    return RawFrame(own, bytes(msg.data), self.now_ns())
                if can_id not in self._to_wire:  # else: other traffic on a moved identifier
                    return RawFrame(can_id, bytes(msg.data), self.now_ns())
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def _close(self) -> None:
        self.bus.shutdown()
