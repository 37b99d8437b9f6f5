"""A host's router answers clock queries with its time and its zenoh id, and a node's
endpoint names the routers it is connected to: how a run over several hosts puts each node's
latencies on one clock."""

from __future__ import annotations

import uuid

from nvsc.runtime.busspec import free_port
from nvsc.runtime.clocksync import measure_offsets, serve_clock
from transport.can_bus import CanTransport
from transport.zenoh_bus import ZenohTransport, open_session


def test_a_routers_clock_reply_names_its_zenoh_id_and_nodes_name_their_routers() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session([ep], [], "router")
    rs = router.acquire()
    q = serve_clock(rs, "host-x")
    client = open_session([], [ep], "client")
    node = ZenohTransport(prefix=f"nvsc/test-{uuid.uuid4().hex[:8]}", session=client)
    try:
        zid = str(rs.info.zid())  # a client's session opens once it reached its router
        assert node.router_ids() == [zid]
        got = measure_offsets(node.session, samples=4)
        assert set(got) == {"host-x"}
        off = got["host-x"]
        assert off.router_zid == zid and off.samples == 4
        # one kernel clock: the true offset is 0, and the estimate is within half the round
        # trip of its exchange by construction
        assert abs(off.offset_ns) <= off.rtt_ns / 2 + 1
    finally:
        node.close()
        q.undeclare()
        router.release()
    can = CanTransport("virtual", f"clk-{uuid.uuid4().hex[:8]}")
    try:
        assert can.router_ids() == []  # no zenoh session: on the supervisor's host
    finally:
        can.close()
