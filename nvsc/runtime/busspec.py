"""Where a run's nodes meet: the channels on the two sides of the DoS proxy, CAN or zenoh.

The controller side (``ctrl``) carries commands from the controllers and, past the proxy,
the leader's and plants' frames to them; the plant side (``plant``) carries the leader's and
plants' frames and, past the proxy, the commands to the plants. Only the DoS proxy is on
both (the logger and the supervisor listen on both).

``bus.layout`` decides the channels of a side:

- ``shared``: one channel per side (``ctrl``, ``plant``), every frame of the run on it, so
  every endpoint hears ``O(N)`` frames a tick and the bus load grows with the platoon;
- ``per-vehicle``: a channel per vehicle and side (``ctrl/0`` .. ``ctrl/N``, ``plant/0`` ..
  ``plant/N``; 0 is the leader). Vehicle ``v``'s channels carry its command and its state
  broadcast (on the plant side as sent, on the controller side as the proxy let it pass): its
  in-vehicle bus and its V2V broadcast. A controller joins its own channel, its neighbours'
  and the leader's; a plant its own and, for its range sensor, its predecessor's. Every
  vehicle's frames use the same identifiers on its channels (:func:`transport.ids.channel_id_map`),
  so a channel's load does not grow with the platoon and the DBC's 32-vehicle list is no limit.

On CAN a channel is a python-can channel (``udp_multicast``: a group and a port of its own;
``virtual``: a bus name; SocketCAN: an interface); on zenoh, a key prefix.
"""

from __future__ import annotations

import json
import secrets
import socket
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from nvsc.errors import ConfigError, TransportError
from scenarios.schema import BUS_LAYOUTS
from transport.base import Transport, open_transport

SIDES = ("ctrl", "plant")
LAYOUTS = BUS_LAYOUTS


def side_of(channel: str) -> str:
    """``ctrl`` or ``plant``: the side of the proxy a channel is on."""
    return channel.partition("/")[0]


def vehicle_of(channel: str) -> int:
    """The vehicle whose frames a per-vehicle channel carries (0: the leader's, or a shared
    one; ``ctrl/3@2``, vehicle 3's broadcast as controller 2 hears it: 3)."""
    _, _, v = channel.partition("/")
    return int(v.partition("@")[0]) if v else 0


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port that is free on the loopback interface now (TCP or UDP)."""
    fam = socket.AF_INET6 if kind == socket.SOCK_DGRAM else socket.AF_INET
    with socket.socket(fam, kind) as s:
        s.bind(("::1" if fam == socket.AF_INET6 else "127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_port_run(k: int, tries: int = 200) -> int:
    """The first of ``k`` consecutive UDP ports that are free on the loopback interface now."""
    rng = secrets.SystemRandom()
    for _ in range(tries):
        first = rng.randrange(20000, 60000 - k)
        socks: list[socket.socket] = []
        try:
            for p in range(first, first + k):
                s = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("::1", p))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return first
    raise TransportError(f"no {k} consecutive free UDP ports found")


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
        python-can channel of each channel of :meth:`channels`, in that order. Before
        :meth:`for_run` (from the command line), fewer: the shared layout's two; for
        per-vehicle udp_multicast one group (every channel on it, each on a port of its own)
        or two (one per side); for virtual a name that the channels' names extend.
    can_ports
        ``udp_multicast`` port of each channel (before :meth:`for_run`: the first of
        consecutive ports, or none: free ones).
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
    layout
        ``shared`` or ``per-vehicle`` (``bus.layout``).
    n
        Followers of the run (the per-vehicle layout has channels 0..n per side).
    v2v
        ``(source, receiver)`` of every V2V link attacked towards one controller
        (``dos.links.N.receiver``): controller ``receiver`` hears ``source``'s broadcast on a
        channel of its own, ``ctrl/<source>@<receiver>``, which the DoS proxy feeds (and
        drops on) apart from ``ctrl/<source>`` (per-vehicle layout only).
    """

    transport: str
    can_interface: str = "virtual"
    can_channels: tuple[str, ...] = ("nvsc-ctrl", "nvsc-plant")
    can_ports: tuple[int, ...] = (0, 0)
    can_options: dict[str, Any] = field(default_factory=dict)
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh_mode: str = "client"
    zenoh_config: str = ""
    prefix: str = "nvsc/run"
    can_id_map: tuple[tuple[int, int], ...] = ()
    layout: str = "shared"
    n: int = 0
    v2v: tuple[tuple[int, int], ...] = ()
    #: Whether ``can_ports`` were named (``--can-port``): then they are used or refused,
    #: never replaced by free ones.
    fixed_ports: bool = False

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

    def channels(self) -> tuple[str, ...]:
        """The run's channels: ``ctrl``, ``plant`` (shared layout), or ``ctrl/0`` ..
        ``ctrl/N``, ``plant/0`` .. ``plant/N`` (per-vehicle), then ``ctrl/S@R`` for each of
        :attr:`v2v`."""
        if self.layout == "shared":
            return SIDES
        return tuple(f"{side}/{v}" for side in SIDES for v in range(self.n + 1)) + tuple(
            f"ctrl/{src}@{rx}" for src, rx in self.v2v
        )

    def channel(self, side: str, vehicle: int = 0) -> str:
        """The channel that carries ``vehicle``'s frames on ``side`` (the leader: 0)."""
        return side if self.layout == "shared" else f"{side}/{vehicle}"

    def heard_on(self, source: int, receiver: int) -> str:
        """The channel on which controller ``receiver`` hears ``source``'s broadcast: its
        own V2V link's if that is attacked apart (:attr:`v2v`), else the broadcast's."""
        if (source, receiver) in self.v2v:
            return f"ctrl/{source}@{receiver}"
        return self.channel("ctrl", source)

    def for_run(self, layout: str, n: int, v2v: tuple[tuple[int, int], ...] = ()) -> BusSpec:
        """This spec laid out for a run of ``n`` followers: every channel named.

        ``v2v`` are the ``(source, receiver)`` links attacked towards one controller; they
        need the per-vehicle layout (``auto`` then picks it on zenoh too).

        Raises
        ------
        TransportError
            The layout is unknown, the platoon too large for it, the channels given do
            not fit it (e.g. SocketCAN needs an interface per channel), or ``v2v`` links
            asked of the shared layout.
        """
        from transport.ids import MAX_FOLLOWERS, MAX_VEHICLE

        if layout not in LAYOUTS:
            raise TransportError(f"bus.layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
        v2v = tuple(sorted(set(v2v)))
        if v2v and layout == "shared":
            raise TransportError(
                "bus.layout: a state link attacked towards one controller "
                "(dos.links.N.receiver) needs bus.layout = per-vehicle: on a shared channel "
                "every controller hears the same frames, which the proxy forwards or drops "
                "for all of them"
            )
        if layout == "auto" and v2v:
            layout = "per-vehicle"
        if layout == "auto":
            # zenoh: a node subscribes to its keys alone in either layout, and the per-vehicle
            # channels' extra endpoints cost real time (docs/performance.md "Layouts"). Two
            # interfaces named (vcan0,vcan1) or two ports given: the shared layout's sides.
            two = self.transport == "can" and (
                (self.can_interface not in ("udp_multicast", "virtual")
                 and len(self.can_channels) == 2)
                or (self.fixed_ports and len(self.can_ports) == 2))  # fmt: skip
            layout = "shared" if self.transport == "zenoh" or two else "per-vehicle"
        if layout == "shared" and self.transport == "can" and n > MAX_FOLLOWERS:
            raise TransportError(
                f"bus.layout = shared carries at most {MAX_FOLLOWERS} followers on one CAN "
                f"segment (the DBC lists their frames one by one), got {n}: per-vehicle "
                "channels reuse identifiers"
            )
        if n > MAX_VEHICLE:
            raise TransportError(f"a bus run has at most {MAX_VEHICLE} followers, got {n}")
        spec = replace(self, layout=layout, n=n, v2v=v2v)  # (none on shared: refused above)
        names = spec.channels()
        if self.transport != "can" or len(self.can_channels) == len(names):
            if self.transport == "can" and self.can_interface == "udp_multicast":
                return replace(spec, can_ports=spec._ports(len(names)))
            return spec
        if (
            self.can_interface == "virtual"
            and layout != "shared"
            and (
                len(self.can_channels) == 1
                or (
                    len(self.can_channels) == 2
                    and self.can_channels[0].endswith("-ctrl")
                    and self.can_channels[1] == self.can_channels[0][:-5] + "-plant"
                )
            )
        ):
            # A name that the channels' names extend (BusSpec.local's, or --can-channel's).
            base = self.can_channels[0].removesuffix("-ctrl")
            return replace(spec, can_channels=tuple(f"{base}/{c}" for c in names))
        if (
            self.can_interface == "udp_multicast"
            and layout == "per-vehicle"
            and len(self.can_channels) in (1, 2)
        ):
            # One group, or one per side (controller side first).
            groups = tuple(self.can_channels[0 if side_of(c) == "ctrl" else -1] for c in names)
            return replace(spec, can_channels=groups, can_ports=spec._ports(len(names)))
        raise TransportError(
            f"--can-channel: bus.layout = {layout} with {n} followers has {len(names)} channels "
            f"({names[0]} .. {names[-1]}), got {len(self.can_channels)}: name one per channel "
            "(controller side first)"
            + (", or set bus.layout = shared for two" if layout != "shared" else "")
        )

    def _ports(self, k: int) -> tuple[int, ...]:
        """``k`` udp_multicast ports: the ones given, consecutive from the first given, or
        free ones (each channel its own: python-can binds a group's socket to its port on
        every address, so channels on one group are told apart by port)."""
        ports = tuple(p for p in self.can_ports if p)
        if len(ports) == k:
            return ports
        if self.fixed_ports:
            if len(ports) == 1 and k > 2:
                first = ports[0]
                if first + k - 1 > 65535:
                    raise TransportError(f"--can-port: {first} and the {k - 1} ports after it "
                                         "do not fit below 65536")  # fmt: skip
                return tuple(range(first, first + k))
            raise TransportError(
                f"--can-port: {k} channels need {k} ports"
                + (" or the first of consecutive ones" if k > 2 else " (CTRL,PLANT)")
                + f", got {len(ports)}"
            )
        if k == 2:
            a = free_port(socket.SOCK_DGRAM)
            b = a
            while b == a:
                b = free_port(socket.SOCK_DGRAM)
            return (a, b)
        # Consecutive, so that a node started by hand names them by the first one.
        first = free_port_run(k)
        return tuple(range(first, first + k))

    def describe(self) -> list[str]:
        """Where each channel of the run is, with the command that joins it (python-can's
        tools for CAN, a zenoh key expression for zenoh): a line per side for the shared
        layout, a line per side and one for the first follower's channels for per-vehicle."""
        if self.layout != "shared":
            return self._describe_per_vehicle()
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

    def _describe_per_vehicle(self) -> list[str]:
        names = self.channels()
        pairs = "".join(f", ctrl/{a}@{b}" for a, b in self.v2v)
        out = [f"layout: per-vehicle, {len(names)} channels (ctrl/0..{self.n}, plant/0..{self.n}; "
               f"0 is the leader's{pairs})"]  # fmt: skip
        for side in SIDES:
            first, last = names.index(f"{side}/0"), names.index(f"{side}/{self.n}")
            if self.transport == "zenoh":
                where = ", ".join(self.zenoh_connect or self.zenoh_listen) or "zenoh defaults"
                out.append(f"{side} side: zenoh keys {self.prefix}/{side}/<vehicle>/** via {where}")
            elif self.can_interface == "udp_multicast":
                groups = sorted(set(self.can_channels[first : last + 1]))
                p0, p1 = self.can_ports[first], self.can_ports[last]
                ports = (f"{p0}..{p1} (vehicle v: port {p0} + v)" if p1 - p0 == last - first
                         else ", ".join(map(str, self.can_ports[first : last + 1])))  # fmt: skip
                out.append(f"{side} side: udp_multicast group {', '.join(groups)} ports {ports}")
            else:
                out.append(f"{side} side: {self.can_interface} channels "
                           f"{self.can_channels[first]} .. {self.can_channels[last]}")  # fmt: skip
        if self.transport == "can" and self.can_interface == "udp_multicast" and self.n:
            i = names.index("plant/1")
            g, port = self.can_channels[i], self.can_ports[i]
            out.append(f"plant/1 (join: python -m can.viewer -i udp_multicast -c {g} "
                       f"--bus-kwargs port={port} hop_limit=0)")  # fmt: skip
        for src, rx in self.v2v:
            c = f"ctrl/{src}@{rx}"
            i = names.index(c)
            if self.transport == "zenoh":
                where = f"zenoh keys {self.prefix}/{c}/**"
            elif self.can_interface == "udp_multicast":
                where = f"udp_multicast group {self.can_channels[i]} port {self.can_ports[i]}"
            else:
                where = f"{self.can_interface} channel {self.can_channels[i]}"
            out.append(f"{c}: vehicle {src}'s broadcast as controller {rx} hears it (its V2V "
                       f"link, attacked apart): {where}")  # fmt: skip
        return out

    def to_json(self) -> str:
        """The spec as JSON (passed to node processes)."""
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> BusSpec:
        """Inverse of :meth:`to_json`; anything else is a one-line :class:`ConfigError`
        (``--bus-json``: what a supervisor passes its nodes)."""
        try:
            d = json.loads(text)
            for k in ("can_channels", "can_ports", "zenoh_connect", "zenoh_listen"):
                d[k] = tuple(d[k])
            d["v2v"] = tuple((int(a), int(b)) for a, b in d.get("v2v", ()))
            d["can_id_map"] = tuple((int(a), int(b)) for a, b in d.get("can_id_map", ()))
            return cls(**d)
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            why = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ConfigError("--bus-json", "", f"not a bus spec of nvsc run ({why})") from exc

    def with_dbc(self, dbc: str) -> BusSpec:
        """This spec with the identifier map of the ``bus.dbc`` override ``dbc`` (if any)."""
        if not dbc:
            return replace(self, can_id_map=())
        from transport.dbcmap import read_id_map

        return replace(self, can_id_map=tuple(sorted(read_id_map(dbc).items())))

    def can_config(self, channel: str) -> dict[str, Any]:
        """Keyword arguments of the CAN endpoint on ``channel`` (one of :meth:`channels`)."""
        names = self.channels()
        if channel not in names:
            raise TransportError(f"no channel {channel!r} in this run (channels: "
                                 f"{names[0]} .. {names[-1]})")  # fmt: skip
        i = names.index(channel)
        cfg: dict[str, Any] = {"interface": self.can_interface, "channel": self.can_channels[i]}
        if self.can_interface == "udp_multicast":
            cfg.update(port=self.can_ports[i], hop_limit=0)
        cfg.update(self.can_options)
        override = dict(self.can_id_map)
        id_map = {}
        if self.layout != "shared":
            from transport.ids import channel_id_map

            id_map = channel_id_map(vehicle_of(channel))
        # A per-vehicle channel's frames sit at their kinds' base identifiers, which a
        # bus.dbc override may move in turn.
        # A move of the vehicle's own message (Command_3) wins on its channel; else a move of
        # the channels' message (Command) applies to every vehicle's.
        wire = {i: override.get(i, override.get(w, w)) for i, w in id_map.items()}
        slots = set(id_map.values())
        for i, w in override.items():
            if i not in slots:
                wire.setdefault(i, w)
        wire = {i: w for i, w in wire.items() if i != w}
        if wire:
            cfg["id_map"] = wire
        return cfg

    def open_sides(
        self, sides: tuple[str, ...], interest: dict[str, set[int] | None] | None = None
    ) -> dict[str, Transport]:
        """Endpoints on the channels ``sides`` (names of :meth:`channels`); on zenoh they
        share one session.

        ``interest`` names, per channel, the only identifiers the endpoint wants (``None``:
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
