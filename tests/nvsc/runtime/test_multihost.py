"""One run over two hosts: two network namespaces joined by a veth pair, with addresses that
exist only inside them (an IPv6 ULA), a zenoh router on each, the supervisor, controllers,
DoS proxy and logger on one, the leader and the plants on the other; one merged log with the
second host's clock offset, measured over zenoh, recorded."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from nvsc.mcaplog import iter_messages, read_metadata

SETS = ["--set", "scenario.duration_s=2", "--set", "metrics.window_s=[1,2]"]
REMOTE = ["leader", *(f"plant-{i}" for i in range(1, 6))]


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2's ip is not installed"
    probe = f"nvsc-probe-{uuid.uuid4().hex[:6]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


WHY_NOT = _why_not()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=WHY_NOT or "")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.fixture
def hosts() -> Iterator[tuple[str, str, str, str]]:
    """Namespaces A and B and their addresses; removed afterwards."""
    tag = uuid.uuid4().hex[:6]
    a, b = f"nvsc-{tag}-a", f"nvsc-{tag}-b"
    va, vb = f"nv{tag}a", f"nv{tag}b"
    net = f"fd4e:5643:{int(tag[:4], 16):x}"
    addr_a, addr_b = f"{net}::1", f"{net}::2"
    try:
        _ip("netns", "add", a)
        _ip("netns", "add", b)
        _ip("link", "add", va, "type", "veth", "peer", "name", vb)
        _ip("link", "set", va, "netns", a)
        _ip("link", "set", vb, "netns", b)
        _ip("-n", a, "addr", "add", f"{addr_a}/64", "dev", va, "nodad")
        _ip("-n", b, "addr", "add", f"{addr_b}/64", "dev", vb, "nodad")
        for ns, dev in ((a, va), (b, vb)):
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
        yield a, b, addr_a, addr_b
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _routes(ns: str) -> list[str]:
    out = subprocess.run(["ip", "-n", ns, "-6", "route"], capture_output=True, text=True).stdout
    out += subprocess.run(["ip", "-n", ns, "-4", "route"], capture_output=True, text=True).stdout
    return [ln for ln in out.splitlines() if ln.strip()]


def test_a_run_over_two_hosts_merges_into_one_log_with_their_clock_offset(
    hosts: tuple[str, str, str, str], tmp_path: Path
) -> None:
    ns_a, ns_b, addr_a, addr_b = hosts
    # Nothing can leave the two namespaces: their only routes are the veth's own prefix
    # (no default route, no address of the host's interfaces).
    for ns in (ns_a, ns_b):
        routes = _routes(ns)
        assert routes and all(r.startswith(("fd4e:", "fe80::")) for r in routes), routes
    wd = tmp_path / "journals"
    wd.mkdir()
    py = [sys.executable, "-m", "nvsc_cli"]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    env = {k: v for k, v in env.items() if not k.startswith("NVSC_")}
    prefix = f"nvsc/mh{uuid.uuid4().hex[:8]}"
    procs: list[subprocess.Popen[str]] = []

    def start(ns: str, *args: str, out: Path) -> subprocess.Popen[str]:
        p = subprocess.Popen(["ip", "netns", "exec", ns, *py, *args], stdout=out.open("w"),
                             stderr=subprocess.STDOUT, text=True, env=env)  # fmt: skip
        procs.append(p)
        return p

    try:
        sup = subprocess.Popen(
            ["ip", "netns", "exec", ns_a, *py, "run", "paper-dos", *SETS, "--transport", "zenoh",
             "--zenoh-listen", f"tcp/[{addr_a}]:7447", "--allow-network", "--zenoh-prefix",
             prefix, "--remote", ",".join(REMOTE), "--keep-journals", str(wd), "--speed",
             "0.25", "--json", "-o", str(tmp_path / "run.mcap")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip
        procs.append(sup)
        start(ns_b, "router", "--zenoh-listen", f"tcp/[{addr_b}]:7448", "--zenoh-connect",
              f"tcp/[{addr_a}]:7447", "--allow-network", "--name", "host-b",
              out=tmp_path / "router.log")  # fmt: skip
        # The supervisor waits for the remote nodes' hellos (they retry until it is there).
        start(ns_b, "node", "host", "paper-dos", *SETS, "--nodes", ",".join(REMOTE),
              "--transport", "zenoh", "--zenoh-connect", f"tcp/[{addr_b}]:7448", "--prefix",
              prefix, "--journal-dir", str(wd), "--speed", "0.25", out=tmp_path / "host-b.log")  # fmt: skip
        stdout, stderr = sup.communicate(timeout=400)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
    assert sup.returncode in (0, 3), stderr  # 3: a loaded machine did not hold real time
    body = json.loads(stdout)
    assert body["dead_nodes"] == [] and body["journal_errors"] == []
    assert body["remote"] == REMOTE
    off = body["clock_offsets"]["host-b"]
    # The namespaces share one kernel clock: the true offset is 0, and the estimate is
    # within half the round trip of its exchange by construction.
    assert abs(off["offset_ns"]) <= off["rtt_ns"] / 2 and off["samples"] >= 8
    # Each remote node is placed on host-b by the router it was connected to, and every
    # command crossed the hosts: its latency is on the supervisor's clock through the offset.
    lc = body["bus"]["latency_clock"]
    assert lc["hosts"] == dict.fromkeys(sorted(REMOTE), "host-b")
    assert lc["cross_host_commands"] == body["bus"]["latency_us"]["n"] > 0
    assert lc["uncertainty_us"] == round(off["rtt_ns"] / 2 / 1e3, 3)
    m = body["metrics"]
    assert not m["collided"]
    links = body["bus"]["links"]
    for i in range(1, 6):
        c = links[f"command/{i}"]
        rejected = sum(c[k] for k in ("invalid", "stale", "sm_rejected", "conflict", "rate",
                                      "quarantined"))  # fmt: skip
        # Commands cross the hosts: none is invented or counted twice, most are applied,
        # and a run that held real time (exit 0) applied all but the edges' few.
        assert c["accepted"] + rejected <= c["forwarded"] <= c["sent"], (i, c)
        assert c["accepted"] >= c["forwarded"] / 2, (i, c)
        if sup.returncode == 0:
            assert c["accepted"] >= c["forwarded"] - 5, (i, c)
    # One log: the remote nodes' journals are in it, and so is the offset.
    meta = read_metadata(tmp_path / "run.mcap")["nvsc"]
    assert json.loads(meta["clock_offsets"])["host-b"]["offset_ns"] == off["offset_ns"]
    assert meta["remote"] == ",".join(REMOTE)
    topics = {m.topic for m in iter_messages(tmp_path / "run.mcap")}
    for n in (*REMOTE, "controller-1"):
        assert f"/node/{n}/timing" in topics, n
