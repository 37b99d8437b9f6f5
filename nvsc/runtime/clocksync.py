"""Clock offsets between hosts, measured over zenoh.

A host's ``nvsc router`` answers queries on ``nvsc/clock/<host>`` with its Unix time; the
supervisor asks every host several times and keeps, per host, the exchange with the shortest
round trip (the NTP estimate): ``offset = t_host - (t_sent + t_received) / 2``, wrong by at
most half that round trip. The offsets are recorded in the run's metadata, so that times of
nodes on different hosts can be put on one clock.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any

#: Key expression of the clock service of every host.
CLOCK_KEYS = "nvsc/clock/*"
#: Exchanges per host; the one with the shortest round trip is kept.
SAMPLES = 16


def clock_key(host: str) -> str:
    """The key a host's clock answers on."""
    return f"nvsc/clock/{host}"


@dataclass(frozen=True)
class ClockOffset:
    """One host's clock against this one's.

    Attributes
    ----------
    host
        The host's name (its router's ``--name``).
    offset_ns
        Its Unix clock minus this host's (ns).
    rtt_ns
        Round trip of the exchange the offset comes from (ns): the offset is within
        ``rtt_ns / 2`` of the truth.
    samples
        Exchanges that were answered.
    router_zid
        The zenoh id of the host's router (how a node's journal, which records the routers
        its session is connected to, is placed on its host; empty from routers of earlier
        versions).
    """

    host: str
    offset_ns: int
    rtt_ns: int
    samples: int
    router_zid: str = ""


def serve_clock(session: Any, host: str) -> Any:
    """Answer clock queries for ``host`` on ``session`` (keep the returned queryable)."""

    zid = str(session.info.zid())

    def reply(query: Any) -> None:
        query.reply(clock_key(host), json.dumps({"unix_ns": time.time_ns(), "zid": zid}))

    return session.declare_queryable(clock_key(host), reply)


def measure_offsets(
    session: Any, samples: int = SAMPLES, timeout_s: float = 1.0
) -> dict[str, ClockOffset]:
    """Every answering host's offset (hosts that do not answer are left out)."""
    best: dict[str, tuple[int, int, int]] = {}  # host -> (rtt, offset, answered)
    zids: dict[str, str] = {}
    for _ in range(samples):
        t1 = time.time_ns()
        got: list[tuple[str, int]] = []
        for r in session.get(CLOCK_KEYS, timeout=timeout_s):
            ok = getattr(r, "ok", None)
            if ok is None:
                continue
            try:
                body = json.loads(ok.payload.to_bytes())
                t2 = int(body["unix_ns"])
            except (ValueError, KeyError, TypeError):
                continue
            host = str(ok.key_expr).rsplit("/", 1)[-1]
            got.append((host, t2))
            if isinstance(body.get("zid"), str):
                zids[host] = body["zid"]
        t4 = time.time_ns()
        for host, t2 in got:
            rtt, off = t4 - t1, t2 - (t1 + t4) // 2
            prev = best.get(host)
            n = (prev[2] if prev else 0) + 1
            best[host] = (rtt, off, n) if prev is None or rtt < prev[0] else (*prev[:2], n)
    return {h: ClockOffset(h, off, rtt, n, zids.get(h, "")) for h, (rtt, off, n) in best.items()}


__all__ = ["CLOCK_KEYS", "ClockOffset", "clock_key", "measure_offsets", "serve_clock"]
