"""Where a run's nodes meet: the two sides of the DoS proxy on CAN or zenoh.

The controller side (``ctrl``) carries commands from the controllers; the plant side
(``plant``) carries the leader's and plants' frames. Only the DoS proxy is on both (the
logger and the supervisor listen on both). On CAN the sides are two channels (two
``udp_multicast`` groups and ports, two virtual buses, two SocketCAN interfaces); on zenoh
they are two key prefixes.
"""

from __future__ import annotations

import json
import secrets
import socket
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from nvsc.errors import TransportError
from transport.base import Transport, open_transport

SIDES = ("ctrl", "plant")


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port that is free on the loopback interface now (TCP or UDP)."""
    fam = socket.AF_INET6 if kind == socket.SOCK_DGRAM else socket.AF_INET
    with socket.socket(fam, kind) as s:
        s.bind(("::1" if fam == socket.AF_INET6 else "127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class BusSpec:
    """Endpoint configuration shared by every node of a run.

    Attributes
    ----------
    transport
        ``can`` or ``zenoh``.
    can_interface
        python-can interface (``virtual``, ``udp_multicast``, ``socketcan``, ...).
    can_channels
        Channel of each side, controller side first.
    can_ports
        ``udp_multicast`` port of each side.
    can_options
        Extra :class:`can.Bus` keyword arguments (e.g. ``bitrate``).
    zenoh_connect, zenoh_listen
        zenoh endpoints of every node.
    zenoh_mode
        ``client`` (through a router, the supervisor's by default) or ``peer``.
    zenoh_config
        A zenoh configuration file (JSON5) to start from; the endpoints and mode above
        override it where given.
    prefix
        zenoh key prefix of the run; the sides are ``<prefix>/ctrl`` and ``<prefix>/plant``.
    can_id_map
        ``(nvsc identifier, wire identifier)`` of every CAN frame a ``bus.dbc`` override
        moves (:func:`transport.dbcmap.read_id_map`); the CAN endpoints translate.
    """

    transport: str
    can_interface: str = "virtual"
    can_channels: tuple[str, str] = ("nvsc-ctrl", "nvsc-plant")
    can_ports: tuple[int, int] = (0, 0)
    can_options: dict[str, Any] = field(default_factory=dict)
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh_mode: str = "client"
    zenoh_config: str = ""
    prefix: str = "nvsc/run"
    can_id_map: tuple[tuple[int, int], ...] = ()

    @classmethod
    def local(cls, transport: str, can_interface: str = "udp_multicast") -> BusSpec:
        """A fresh spec for a run on this host that no other run or test can hear.

        udp_multicast gets two random interface-local groups (``ff11::/16``, hop limit 0)
        and two free ports; virtual buses get unique names; zenoh gets a unique prefix (the
        router endpoint is added by the supervisor).
        """
        run = secrets.token_hex(4)
        if transport == "zenoh":
            return cls("zenoh", prefix=f"nvsc/{run}")
        if transport != "can":
            raise TransportError(f"unknown transport {transport!r}; known: can, zenoh")
        if can_interface == "udp_multicast":
            a, b = secrets.token_hex(2), secrets.token_hex(2)
            return cls(
                "can",
                "udp_multicast",
                (f"ff11::4e56:{a}:{b}:1", f"ff11::4e56:{a}:{b}:2"),
                (free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)),
            )
        if can_interface == "virtual":
            return cls("can", "virtual", (f"nvsc-{run}-ctrl", f"nvsc-{run}-plant"))
        raise TransportError(
            f"CAN interface {can_interface!r} needs its channels: --can-channel CTRL,PLANT"
        )

    def describe(self) -> list[str]:
        """Where each side of the run is, one line per side, with the command that joins it
        (python-can's tools for CAN, a zenoh key expression for zenoh)."""
        out = []
        for i, side in enumerate(SIDES):
            if self.transport == "zenoh":
                where = ", ".join(self.zenoh_connect or self.zenoh_listen) or "zenoh defaults"
                out.append(f"{side} side: zenoh keys {self.prefix}/{side}/** via {where}")
            elif self.can_interface == "udp_multicast":
                g, port = self.can_channels[i], self.can_ports[i]
                out.append(
                    f"{side} side: udp_multicast group {g} port {port} (join: python -m "
                    f"can.viewer -i udp_multicast -c {g} --bus-kwargs port={port} hop_limit=0)"
                )
            else:
                out.append(f"{side} side: {self.can_interface} channel {self.can_channels[i]}")
        return out

    def to_json(self) -> str:
        """The spec as JSON (passed to node processes)."""
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> BusSpec:
        """Inverse of :meth:`to_json`."""
        d = json.loads(text)
        for k in ("can_channels", "can_ports", "zenoh_connect", "zenoh_listen"):
            d[k] = tuple(d[k])
        d["can_id_map"] = tuple((int(a), int(b)) for a, b in d.get("can_id_map", ()))
        return cls(**d)

    def with_dbc(self, dbc: str) -> BusSpec:
        """This spec with the identifier map of the ``bus.dbc`` override ``dbc`` (if any)."""
        if not dbc:
            return replace(self, can_id_map=())
        from transport.dbcmap import read_id_map

        return replace(self, can_id_map=tuple(sorted(read_id_map(dbc).items())))

    def can_config(self, side: str) -> dict[str, Any]:
        """Keyword arguments of the CAN endpoint on ``side``."""
        i = SIDES.index(side)
        cfg: dict[str, Any] = {"interface": self.can_interface, "channel": self.can_channels[i]}
        if self.can_interface == "udp_multicast":
            cfg.update(port=self.can_ports[i], hop_limit=0)
        cfg.update(self.can_options)
        if self.can_id_map:
            cfg["id_map"] = dict(self.can_id_map)
        return cfg

    def open_sides(
        self, sides: tuple[str, ...], interest: dict[str, set[int] | None] | None = None
    ) -> dict[str, Transport]:
        """Endpoints on ``sides``; on zenoh they share one session.

        ``interest`` names, per side, the only identifiers the endpoint wants (``None``:
        all). zenoh then subscribes to those keys alone, so the router does not send the
        rest; on CAN they become python-can ``can_filters`` (in the kernel on SocketCAN).
        """
        interest = interest or {}
        if self.transport == "can":
            out: dict[str, Transport] = {}
            try:
                for side in sides:
                    cfg = self.can_config(side)
                    want = interest.get(side)
                    if want is not None:
                        cfg["can_filters"] = [
                            {"can_id": i, "can_mask": 0x7FF, "extended": False}
                            for i in sorted(want)
                        ]
                    out[side] = open_transport("can", **cfg)
            except BaseException:
                for t in out.values():
                    t.close()
                raise
            return out
        from transport.zenoh_bus import ZenohTransport, open_session

        session = open_session(
            list(self.zenoh_listen), list(self.zenoh_connect), self.zenoh_mode,
            self.zenoh_config or None,
        )  # fmt: skip
        return {
            side: ZenohTransport(
                prefix=f"{self.prefix}/{side}", session=session, only=interest.get(side)
            )
            for side in sides
        }
