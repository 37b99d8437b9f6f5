"""``nvsc run``: start every node of a bus run, start the clock, watch them, merge the logs.

Nodes run as separate processes (``nvsc node ROLE``), or as threads of this process on
python-can's ``virtual`` bus (which exists only within one process). The supervisor waits
until every node has said hello on the bus, broadcasts run time zero, shows progress, and
stops at the scenario's end or on Ctrl-C/SIGTERM. Children get SIGTERM (and their journals
are finished) before the supervisor exits; a child whose supervisor dies gets SIGTERM from
the kernel (``PR_SET_PDEATHSIG``), so no node outlives its run.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from nvsc.errors import (
    EXIT_DIVERGED,
    EXIT_INTERRUPTED,
    EXIT_NODE_DIED,
    EXIT_OVERRUN,
    ConfigError,
    LogError,
    NvscError,
    TransportError,
)
from nvsc.runtime.busspec import BusSpec, free_port
from nvsc.runtime.forkserver import (
    ForkedProcess,
    ForkServer,
    ForkServerError,
    detach_child,
    warm_parent,
)
from nvsc.runtime.journal import JournalData
from nvsc.runtime.merge import Merged, merge_run, read_journals, write_run_log
from nvsc.runtime.nodes import NODES, Node, warm_up
from nvsc.runtime.placement import PLACEMENTS, node_names, restart_refusal
from nvsc.runtime.placement import resolve as resolve_placement
from nvsc.runtime.sched import Scheduler, Task
from nvsc.runtime.signals import SignalRelay
from nvsc.setup import RunSetup
from transport import frames, ids, secoc
from transport.base import Transport

#: How long to wait for every node's first hello (s); the first start compiles the JIT.
HELLO_TIMEOUT_S = 120.0
#: Lead time between the start broadcast and run time zero (s).
START_LEAD_S = 0.5
STDERR_LINES = 12
ZENOH_NODE_RUNTIME = (
    "(rx: (handover: app), acc: (handover: app), net: (handover: app), "
    "app: (worker_threads: 1, max_blocking_threads: 1), tx: (worker_threads: 1))"
)


def node_env() -> dict[str, str]:
    """The environment of a run's node processes (and of the fork servers they come from)."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    # A node's zenoh session needs few threads; a dozen sessions with zenoh's default
    # pools (sized for the whole machine) thrash two cores.
    env.setdefault("ZENOH_RUNTIME", ZENOH_NODE_RUNTIME)
    # The scenario file is already resolved; the environment must not override it twice.
    return {k: v for k, v in env.items() if not k.startswith("NVSC_")}


class RunError(NvscError):
    """A bus run could not start or a node failed."""


@dataclass(frozen=True)
class DeadNode:
    """A node that ended before the run did, or with an error."""

    name: str
    returncode: int | None
    stderr_tail: list[str]


@dataclass(frozen=True)
class Restart:
    """A controller that died and was replaced by the warm standby.

    Attributes
    ----------
    name
        The node that died (``controller-I``).
    returncode
        Its exit status (``-9``: killed).
    died_run_s, resumed_run_s
        Run time at which the supervisor saw it die, and at which the standby took over (s).
    journal
        The replacement's journal name (``controller-I.r1``).
    """

    name: str
    returncode: int | None
    died_run_s: float
    resumed_run_s: float
    journal: str


@dataclass(frozen=True)
class KillRecord:
    """A process fault the supervisor injected: ``node`` got SIGKILL at ``run_s``."""

    node: str
    planned_run_s: float
    run_s: float


@dataclass(frozen=True)
class StopRecord:
    """A plant that left physical bounds ended its run at ``run_s``: the supervisor stopped
    every node there (its journal's ``diverged`` event says which bound)."""

    node: str
    run_s: float


@dataclass
class RunOutcome:
    """What ``nvsc run`` reports."""

    merged: Merged | None
    dead: list[DeadNode]
    interrupted: bool
    wall_s: float
    log_path: Path | None = None
    bus: BusSpec | None = None
    restarts: list[Restart] = field(default_factory=list)
    kills: list[KillRecord] = field(default_factory=list)
    #: Nodes that ended normally but whose journal is cut short or missing: their records
    #: after the cut are lost, so the run's result is incomplete (``nvsc run`` exits 1).
    journal_errors: list[str] = field(default_factory=list)
    #: The plant whose runaway stopped the run, and when the supervisor saw it.
    stopped_by: StopRecord | None = None
    #: Hosts' clocks against this one's (``nvsc router`` hosts of a zenoh run).
    clock_offsets: dict[str, Any] = field(default_factory=dict)
    #: Hellos before the start that were no node of this run's (name -> frames).
    foreign_hellos: dict[str, int] = field(default_factory=dict)

    def exit_status(self, allow_overrun: bool = False) -> int:
        """The exit status ``nvsc run`` gives this run, first reason first: interrupted
        (130), a node died or a journal lost records (1), real time not held (3, unless
        ``allow_overrun``: an overloaded run's runaway says nothing of the controller), the
        platoon left physical bounds (4), else 0."""
        if self.interrupted:
            return EXIT_INTERRUPTED
        if self.dead or self.journal_errors:
            return EXIT_NODE_DIED
        rt = self.merged.bus["real_time"] if self.merged is not None else None
        if rt is not None and not rt["held"] and not allow_overrun:
            return EXIT_OVERRUN
        if (self.merged is not None and self.merged.metrics.get("diverged")) or self.stopped_by:
            return EXIT_DIVERGED
        return 0


def _name(role: str, index: int) -> str:
    return f"{role}-{index}" if index else role


@contextlib.contextmanager
def _realtime(priority: int) -> Iterator[None]:
    """Run the body (and the threads it starts) SCHED_FIFO at ``priority`` where allowed."""
    if priority <= 0:
        yield
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        yield
        return
    try:
        yield
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _priority_of(role: str, priority: int) -> int:
    """The real-time priority of a node process: the logger's is below the control path's
    (still above normal processes). It only records, from socket buffers that hold what
    comes meanwhile and with each frame's kernel receive time, so in the burst at every
    tick's start the leader, plants, proxy and controllers run first."""
    if role == "logger" and priority > 1:
        return max(1, priority // 2)
    return priority


class _Hellos:
    """Collects ``NodeHello`` frames from the supervisor's endpoints."""

    def __init__(self, ports: dict[str, Transport], ring: secoc.KeyRing | None = None) -> None:
        self.ports = ports
        self.ring = ring
        self.state: dict[tuple[str, int], int] = {}
        #: Hellos that are not a node of this run, or that carry another process's id (a
        #: forger's, or a stray process's): they make no node ready. Key -> frames.
        self.foreign: dict[str, int] = {}
        #: What each node's process id is, modulo 256 (a hello carries that), where known.
        self._pid_byte: dict[tuple[str, int], int] = {}
        self._known: set[tuple[str, int]] | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threads = [
            threading.Thread(target=self._listen, args=(p,), daemon=True) for p in ports.values()
        ]
        for t in self._threads:
            t.start()

    def _listen(self, port: Transport) -> None:
        hid = ids.NODE_HELLO.can_id()
        while not self._stop.is_set():
            try:
                f = port.recv(0.05)
            except TransportError:
                return
            if f is None or f.can_id != hid:
                continue
            try:
                h = frames.decode(f.can_id, f.data)
            except NvscError:
                continue
            assert isinstance(h, frames.NodeHello)
            role = frames.ROLE_NAMES.get(h.role)
            key = (role or f"role{h.role}", h.index)
            if self.ring is not None and (role is None or not secoc.verify_hello(
                    self.ring.key(secoc.hello_link(role, h.index)), h)):  # fmt: skip
                name = f"{_name(*key)} (no valid MAC)"
                with self._lock:
                    self.foreign[name] = self.foreign.get(name, 0) + 1
                continue
            with self._lock:
                want_pid = self._pid_byte.get(key)
                if (role is None or (self._known is not None and key not in self._known)
                        or (want_pid is not None and h.pid != want_pid)):  # fmt: skip
                    name = _name(*key) + ("" if want_pid is None or h.pid == want_pid
                                          else f" (pid byte {h.pid}, not {want_pid})")  # fmt: skip
                    self.foreign[name] = self.foreign.get(name, 0) + 1
                    continue
                self.state[key] = max(self.state.get(key, 0), h.state)

    def expect(self, nodes: set[tuple[str, int]], pid_bytes: dict[tuple[str, int], int]) -> None:
        """The run's nodes, and the process id (mod 256) of those this supervisor started."""
        with self._lock:
            self._known = set(nodes)
            self._pid_byte = dict(pid_bytes)

    def state_of(self, role: str, index: int) -> int:
        """The latest state a node announced (-1: never heard)."""
        with self._lock:
            return self.state.get((role, index), -1)

    def heard(self) -> set[tuple[str, int]]:
        with self._lock:
            return set(self.state)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)


class _Child:
    """A node: a process, or a thread of this process."""

    def __init__(self, role: str, index: int) -> None:
        self.role, self.index = role, index
        self.name = _name(role, index)
        self.proc: subprocess.Popen[bytes] | ForkedProcess | None = None
        #: A node hosted by this process's scheduler (python-can ``virtual``).
        self.task: Task | None = None
        self.stderr_path: Path | None = None
        self.error: str | None = None
        self.stop = threading.Event()
        #: A controller whose standby took over: not reported as dead.
        self.replaced = False
        #: A standby's "I am ready" file.
        self.ready_path: Path | None = None
        #: A thread node's runaway (a process node says so with its exit status).
        self.thread_diverged = False
        #: A node in a host process: where the host writes the node's exit status when it
        #: ends (the process goes on with its other nodes).
        self.exit_path: Path | None = None
        #: A node started elsewhere (``nvsc run --remote``): alive until its FINISHED hello.
        self.remote: _Hellos | None = None

    def _hosted_status(self) -> int | None:
        if self.exit_path is None:
            return None
        try:
            return int(self.exit_path.read_text().strip())
        except (OSError, ValueError):
            return None

    def alive(self) -> bool:
        if self.remote is not None:
            return self.remote.state_of(self.role, self.index) < 2  # 2: FINISHED
        if self.proc is not None:
            return self.proc.poll() is None and self._hosted_status() is None
        return self.task is not None and not self.task.done

    def returncode(self) -> int | None:
        if self.remote is not None:
            return None if self.alive() else 0
        if self.proc is not None:
            rc = self.proc.poll()
            hosted = self._hosted_status()
            return hosted if hosted is not None else rc
        if self.alive():
            return None
        return 1 if self.error else (EXIT_DIVERGED if self.thread_diverged else 0)

    def diverged(self) -> bool:
        """A plant that ended its run at a runaway (not a death: the run stops there)."""
        return self.role == "plant" and self.returncode() == EXIT_DIVERGED

    def stderr_tail(self) -> list[str]:
        if self.error is not None:
            return self.error.strip().splitlines()[-STDERR_LINES:]
        if self.stderr_path is not None and self.stderr_path.exists():
            lines = self.stderr_path.read_text(errors="replace").strip().splitlines()
            return lines[-STDERR_LINES:]
        return []

    def terminate(self, signal_proc: bool = True) -> None:
        """Ask the node to stop (``signal_proc``: with SIGTERM to its process; the nodes of
        a host share one, which needs one signal, not one per node)."""
        if self.proc is not None and self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()  # a standby waiting for its order reads EOF
        if signal_proc and self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)
        self.stop.set()

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()


@dataclass
class Supervisor:
    """Runs one scenario over a bus.

    Parameters
    ----------
    setup
        The run's setup.
    scenario_toml
        The resolved scenario (every node loads exactly this).
    bus
        Where the nodes meet (:meth:`BusSpec.local` for a run on this host).
    speed
        Run time per wall time.
    threads
        Run the nodes as threads of this process (required for python-can ``virtual``).
    workdir
        Where journals, the scenario file and node stderr go (default: a temporary dir).
    progress
        Called with the run time (s) about ten times a second.
    on_bus
        Called once with the run's settled bus, before the nodes start (``nvsc run`` prints
        where each side is and how to join it).
    rt_priority
        SCHED_FIFO priority of the node processes (0: normal scheduling).
    restart
        Keep a warm standby controller process; when a controller dies it takes over at
        the next tick (``nvsc run --restart``).
    keep_journals
        Keep the journals after a run log was written from them (they are always kept if
        the log could not be written: ``nvsc log recover`` merges them).
    placement
        Which nodes share a process (:data:`PLACEMENTS`, or ``auto``:
        :func:`nvsc.runtime.placement.resolve`). A kill (``[[kills]]``) kills the
        process that hosts the node, with every node it hosts; ``--restart`` replaces a
        controller process, so it needs ``node``. Ignored with ``threads`` (every node is
        then on one scheduler in this process).
    """

    setup: RunSetup
    scenario_toml: str
    bus: BusSpec
    speed: float = 1.0
    threads: bool = False
    workdir: Path | None = None
    progress: Callable[[float], None] | None = None
    on_bus: Callable[[BusSpec], None] | None = None
    rt_priority: int = 10
    restart: bool = False
    keep_journals: bool = True
    placement: str = "auto"
    #: Fork node processes from a warm fork server (:mod:`nvsc.runtime.forkserver`) rather
    #: than start each from scratch (about 0.8 s of CPU each); ``False``: start each.
    fork_server: bool = True
    #: Nodes started elsewhere (``nvsc node`` on another host, e.g.): not spawned, waited
    #: for by their hellos, their journals expected in ``workdir`` (``nvsc log recover``
    #: merges them there after the fact).
    remote: tuple[str, ...] = ()
    children: list[_Child] = field(default_factory=list)
    _interrupt: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _standby: _Child | None = None
    _restarts: list[Restart] = field(default_factory=list)
    _kills: list[KillRecord] = field(default_factory=list)
    _shutting_down: bool = False
    _t0_ns: int = 0
    _toml: Path | None = None
    _n_standby: int = 0
    _stopped_by: StopRecord | None = None
    _sched: Scheduler | None = None
    _clock_offsets: dict[str, Any] = field(default_factory=dict)
    _forks: ForkServer | None = None
    #: How node processes were started: "fork server", or "exec" and why.
    _spawned_by: str = "exec"

    def __post_init__(self) -> None:
        self.placement = resolve_placement(self.placement, self.setup, self.restart, self.threads)
        if self.placement not in PLACEMENTS:
            raise ConfigError("--placement", "", f"unknown placement {self.placement!r}; "
                              f"known: {', '.join(PLACEMENTS)}")  # fmt: skip
        check_layout(self.setup)

    def interrupt(self) -> None:
        """Ask the run to stop (Ctrl-C, SIGTERM)."""
        self._interrupt.set()

    def run(self, log_path: Path | None = None) -> RunOutcome:
        """Run the scenario; returns the merged result (``None`` if nothing was logged)."""
        tmp = None
        if (self.setup.kills or self.restart) and self.threads:
            raise RunError(
                "process faults ([[kills]], --restart) need separate node processes: "
                "use --can-interface udp_multicast or --transport zenoh, not virtual"
            )
        names = {_name(r, i) for r, i in node_names(self.setup)}
        bad = [r for r in self.remote if r not in names]
        if bad:
            raise RunError(f"--remote: {bad[0]!r} is no node of this run")
        if self.remote and self.threads:
            raise RunError("--remote nodes need a bus that reaches other processes, not virtual")
        killed = {k.node for k in self.setup.kills} & set(self.remote)
        if killed:
            raise RunError(f"[[kills]]: {sorted(killed)[0]} is remote: only nodes this "
                           "supervisor started can be killed")  # fmt: skip
        why = restart_refusal(self.placement, self.setup) if self.restart else None
        if why is not None:
            raise RunError(why)
        if self.workdir is None and log_path is not None:
            # Next to the log, so that a run whose supervisor is killed can be recovered.
            self.workdir = log_path.with_name(log_path.name + ".journals")
            self.keep_journals = False
        if self.workdir is None:
            tmp = tempfile.TemporaryDirectory(prefix="nvsc-run-")
            self.workdir = Path(tmp.name)
        try:
            self.workdir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunError(f"{self.workdir}: cannot create: {exc.strerror}") from exc
        router = None
        try:
            bus = self.bus.with_dbc(self.setup.scenario.bus.dbc).for_run(
                self.setup.scenario.bus.layout, self.setup.n, self.setup.v2v_links()
            )
        except NvscError:
            if tmp is not None:
                tmp.cleanup()
            raise
        try:
            if bus.transport == "zenoh" and not bus.zenoh_connect and not bus.zenoh_config:
                from transport.zenoh_bus import open_session

                ep = f"tcp/127.0.0.1:{free_port()}"
                # The router's threads inherit the scheduling of the thread that starts
                # them: give them the nodes' priority, or real-time nodes starve them.
                # --zenoh-listen: the router listens there too (other hosts' routers and
                # nodes join through it); the nodes here connect to it on loopback.
                with _realtime(self.rt_priority if not self.threads else 0):
                    router = open_session([ep, *bus.zenoh_listen], [], "router")
                router.acquire()
                bus = replace(bus, zenoh_connect=(ep,), zenoh_mode="client", zenoh_listen=())
            self.bus = bus
            if self.on_bus is not None:
                self.on_bus(bus)
            return self._run(log_path)
        finally:
            if router is not None:
                router.release()
            if tmp is not None:
                tmp.cleanup()

    def _run(self, log_path: Path | None) -> RunOutcome:
        assert self.workdir is not None
        setup = self.setup
        wd = self.workdir
        toml = wd / "scenario.toml"
        toml.write_text(self.scenario_toml)
        (wd / "run.json").write_text(json.dumps(self._run_meta()))
        warm_up(setup)
        # Whatever this process already holds (a test's earlier runs, say) must not make the
        # cyclic GC pause the node threads for tens of ms: freeze it out of the collector.
        gc.collect()
        gc.freeze()
        self._ring = None
        self._keydir = None
        if setup.scenario.e2e.mac:
            # The run key stays here; every node process gets only its links' keys, in a
            # file of its own in a private directory removed with the run.
            self._ring = secoc.KeyRing.from_run_key(
                secoc.load_key(setup.scenario.e2e.mac_key_file)
            )  # fmt: skip
            self._keydir = Path(tempfile.mkdtemp(prefix="nvsc-keys-"))
        try:
            return self._run_keyed(log_path, toml)
        finally:
            if self._keydir is not None:
                shutil.rmtree(self._keydir, ignore_errors=True)

    def _key_args(self, name: str, nodes: list[tuple[str, int]]) -> list[str]:
        """``--keys FILE`` for a process hosting ``nodes`` (``e2e.mac``), else nothing."""
        if self._ring is None or self._keydir is None:
            return []
        links: set[str] = set()
        for role, index in nodes:
            links |= NODES[role](self.setup, self.bus, index).links()
        path = self._keydir / f"{name}.keys"
        self._ring.restrict(links).write(path)
        return ["--keys", str(path)]

    def _run_keyed(self, log_path: Path | None, toml: Path) -> RunOutcome:
        assert self.workdir is not None
        setup = self.setup
        wd = self.workdir
        hid = {ids.NODE_HELLO.can_id()}
        chans = self.bus.channels()
        ports = self.bus.open_sides(chans, dict.fromkeys(chans, hid))
        hellos = _Hellos(ports, self._ring)
        old_switch = sys.getswitchinterval()
        if self.threads:
            # Nodes that wait on a bus must get the GIL back within a fraction of a period,
            # not CPython's default 5 ms.
            sys.setswitchinterval(1e-4)
        wall0 = time.monotonic()
        dead: list[DeadNode] = []
        started = False
        try:
            if self.threads:
                for role, index in node_names(setup):
                    self.children.append(self._spawn(role, index, toml))
            else:
                if self.fork_server and len(self.remote) < len(node_names(setup)):
                    self._start_fork_server(toml)
                for group in PLACEMENTS[self.placement](setup):
                    group = [g for g in group if _name(*g) not in self.remote]
                    if not group:
                        continue
                    if len(group) == 1:
                        self.children.append(self._spawn(*group[0], toml))
                    else:
                        self.children.extend(self._spawn_host(group, toml))
            for name in self.remote:
                role, _, idx = name.partition("-")
                c = _Child(role, int(idx or 0))
                c.remote = hellos
                self.children.append(c)
            hellos.expect({(c.role, c.index) for c in self.children},
                          {(c.role, c.index): c.proc.pid % 256 for c in self.children
                           if c.proc is not None})  # fmt: skip
            if self._sched is not None:
                self._sched.start()
            if self.restart:
                self._standby = self._spawn_standby(toml)
            self._await_hellos(hellos)
            if self.bus.transport == "zenoh":
                self._clock_offsets = self._measure_clocks()
            t0 = time.time_ns() + round(START_LEAD_S * 1e9)
            self._t0_ns = t0
            self._toml = toml
            start = frames.RunStart(t0)
            auth = None
            if self._ring is not None:
                auth = secoc.start_auth(self._ring.key(secoc.START_LINK), frames.encode(start)[1])
            for _ in range(3):
                for p in ports.values():
                    p.send_frame(start)
                    if auth is not None:
                        p.send_frame(auth)
                time.sleep(0.01)
            started = True
            wall0 = time.monotonic()
            # The supervisor's own endpoints would only add load from here on (unless remote
            # nodes say through them when they are done).
            if not self.remote:
                hellos.close()
                for p in ports.values():
                    p.close()
            # Kills and hand-overs are on the nodes' time scale: at the nodes' priority, or
            # real-time nodes would delay them by tens of ms on a busy machine.
            with _realtime(self.rt_priority if (self.restart or setup.kills) else 0):
                if self.restart:
                    procs = {id(c.proc): c.proc for c in self.children
                             if c.role == "controller" and c.proc is not None}  # fmt: skip
                    for proc in procs.values():
                        threading.Thread(target=self._reaper, args=(proc, toml),
                                         daemon=True).start()  # fmt: skip
                self._watch(t0, dead)
        finally:
            self._shutdown(dead, started)
            if self._forks is not None:
                self._forks.close()
                self._forks = None
            hellos.close()
            for p in ports.values():
                p.close()
            sys.setswitchinterval(old_switch)
            gc.unfreeze()
        wall = time.monotonic() - wall0
        (wd / "run.json").write_text(json.dumps(self._run_meta(dead, wall)))
        journals = read_journals(journal_paths(wd))
        journal_errors = self._journal_errors(journals, dead) if started else []
        merged = None
        out_path = None
        if started:
            # Every node must have run on the supervisor's time zero: one that took another
            # start (a forger's, when starts carry no MAC) ran another run.
            t0s = {name: int(jd.get("/start")[0][1]["t0_unix_ns"])
                   for name, jd in journals.items() if jd.get("/start")}  # fmt: skip
            off = sorted(n for n, t in t0s.items() if t != self._t0_ns)
            if off:
                dt = (t0s[off[0]] - self._t0_ns) / 1e9
                raise RunError(
                    f"a forged RunStart: {', '.join(off)} started at another time zero than "
                    f"the supervisor's ({dt:+.3f} s); the run is void (e2e.mac authenticates "
                    "the start)"
                )
        if started and any(j.get("/tick") for j in journals.values()):
            merged = merge_run(setup, journals, wall, self._clock_offsets)
            merged.bus["process_faults"] = {
                "kills": [vars(k) for k in self._kills],
                "restarts": [vars(r) for r in self._restarts],
            }
            if log_path is not None:
                try:
                    out_path = write_run_log(log_path, merged, self.scenario_toml,
                                             run_log_meta(self._run_meta(dead, wall)))  # fmt: skip
                except LogError as exc:  # the journals stay: the run is not lost
                    raise LogError(f"{exc}; the run's journals are kept in {wd} (nvsc log "
                                   f"recover {wd} -o {log_path} once there is room)") from exc  # fmt: skip
                if not self.keep_journals:
                    shutil.rmtree(wd, ignore_errors=True)
        return RunOutcome(merged, dead, self._interrupt.is_set(), wall, out_path, self.bus,
                          list(self._restarts), list(self._kills), journal_errors,
                          self._stopped_by, dict(self._clock_offsets),
                          dict(hellos.foreign))  # fmt: skip

    def _journal_errors(self, journals: dict[str, JournalData], dead: list[DeadNode]) -> list[str]:
        """What was lost from the journals of nodes that ended normally (a killed or dead
        node's journal is cut short by its death, and reported as such)."""
        gone = {d.name for d in dead} | {k.node for k in self._kills}
        out = []
        for c in self.children:
            if c.role == "standby" or c.replaced or c.name in gone:
                continue
            if c.returncode() != 0 and not c.diverged():
                continue
            jd = journals.get(c.name)
            if jd is None and c.remote is not None:
                out.append(f"{c.name} (remote): its journal is not in {self.workdir} (copy it "
                           "there and merge with nvsc log recover)")  # fmt: skip
            elif jd is None:
                out.append(f"{c.name}: its journal is missing or unreadable")
            elif not jd.complete:
                n = sum(len(v) for v in jd.topics.values())
                out.append(f"{c.name}: its journal is cut short after {n} records "
                           "(the rest of its records are lost)")  # fmt: skip
        return out

    def _run_meta(self, dead: list[DeadNode] | None = None, wall_s: float = 0.0) -> dict[str, Any]:
        return {
            "transport": self.bus.transport,
            "interface": self.bus.can_interface if self.bus.transport == "can" else "",
            "can_id_map": [list(p) for p in self.bus.can_id_map],
            # Where every side was (groups and ports, zenoh keys and endpoints): a log says
            # how to join a run like it, and a live run can be joined from it.
            "bus": json.loads(self.bus.to_json()),
            "speed": self.speed,
            "placement": self.placement,
            "spawn": self._spawned_by,
            "dead_nodes": [d.name for d in dead or []],
            "wall_s": wall_s,
            "finished": dead is not None,
            "kills": [vars(k) for k in self._kills],
            "restarts": [vars(r) for r in self._restarts],
            "remote": list(self.remote),
            "clock_offsets": {h: vars(o) for h, o in self._clock_offsets.items()},
            # The wall clock at run time zero (Unix ns, the RunStart's): CAN exports are
            # stamped with it plus the run time.
            "t0_unix_ns": self._t0_ns,
        }

    def _measure_clocks(self) -> dict[str, Any]:
        """Offsets of the hosts whose ``nvsc router`` answers (zenoh runs)."""
        from nvsc.runtime.clocksync import measure_offsets
        from transport.zenoh_bus import open_session

        conn = list(self.bus.zenoh_connect)
        try:
            sess = open_session([], conn, "client", self.bus.zenoh_config or None)
        except TransportError:
            return {}
        sess.acquire()
        try:
            return measure_offsets(sess.session)
        finally:
            sess.release()

    # -- process faults ---------------------------------------------------------------

    def _spawn_standby(self, toml: Path) -> _Child:
        """A controller process that loads everything and waits for its index on stdin."""
        assert self.workdir is not None
        self._n_standby += 1
        n = self._n_standby
        c = _Child("standby", n)
        c.stderr_path = self.workdir / f"standby-{n}.stderr"
        ready = self.workdir / f"standby-{n}.ready"
        args = [
            "node", "controller", str(toml), "--standby",
            str(ready), "--bus-json", self.bus.to_json(), "--speed", repr(self.speed),
            "--rt-priority", str(self.rt_priority),
            # It may stand in for any controller.
            *self._key_args(c.name, [("controller", i) for i in range(1, self.setup.n + 1)]),
        ]  # fmt: skip
        c.proc = self._start(args, c.stderr_path, c.name, stdin_pipe=True)
        c.ready_path = ready
        return c

    def _reaper(self, proc: subprocess.Popen[bytes] | ForkedProcess, toml: Path) -> None:
        """Wait for a controllers' process to end; if it died during the run, hand its
        controllers over to the standby."""
        rc = proc.wait()
        if rc != 0:
            self._take_over(proc, rc, toml)

    def _hosted_by(self, proc: object) -> list[_Child]:
        """The controllers that ``proc`` runs (one, or a host's), not yet replaced."""
        with self._lock:
            return [c for c in self.children
                    if c.proc is proc and c.role == "controller" and not c.replaced]  # fmt: skip

    def _take_over(self, proc: object, rc: int | None, toml: Path) -> None:
        """Order the standby to run the controllers of ``proc`` (which died) from the next
        tick, as one node process or, for a host's controllers, as a host; spawn a new one."""
        died = self._run_s()
        end_s = self.setup.n_ticks * self.setup.period_ns / 1e9
        gone = self._hosted_by(proc)
        with self._lock:
            sb = self._standby
            if (not gone or self._shutting_down or sb is None or died >= end_s
                    or not sb.alive() or any(c.replaced for c in gone)):  # fmt: skip
                return
            assert self.workdir is not None
            journals = {c.name: f"{c.name}.r{sum(r.name == c.name for r in self._restarts) + 1}"
                        for c in gone}  # fmt: skip
            order = {"t0_ns": self._t0_ns,
                     "controllers": [{"index": c.index,
                                      "journal": str(self.workdir / f"{journals[c.name]}.mcap")}
                                     for c in gone]}  # fmt: skip
            assert sb.proc is not None and sb.proc.stdin is not None
            try:
                sb.proc.stdin.write((json.dumps(order) + "\n").encode())
                sb.proc.stdin.flush()
            except OSError:
                return
            resumed = self._run_s()
            new = []
            for c in gone:
                c.replaced = True
                r = _Child("controller", c.index)
                r.name, r.proc, r.stderr_path = journals[c.name], sb.proc, sb.stderr_path
                if len(gone) > 1:  # a host: each node's status in its own file
                    r.exit_path = self.workdir / f"{journals[c.name]}.exit"
                new.append(r)
                self._restarts.append(Restart(c.name, rc, died, resumed, journals[c.name]))
            # Children at once: a stop while the next standby loads must end them too.
            self.children.extend(new)
            self._standby = None
            self._toml = toml
        # The next standby loads while the replacement runs (a second death needs it).
        nxt = self._spawn_standby(toml)
        with self._lock:
            if self._shutting_down:
                nxt.terminate()
            self._standby = nxt
        threading.Thread(target=self._reaper, args=(sb.proc, toml), daemon=True).start()

    def _run_s(self) -> float:
        return (time.time_ns() - self._t0_ns) / 1e9 * self.speed

    def _kill_due(self, run_s: float, pending: list[tuple[float, str]]) -> None:
        while pending and pending[0][0] <= run_s:
            planned, name = pending.pop(0)
            with self._lock:
                target = next((c for c in self.children if c.name == name and c.alive()), None)
            if target is not None and target.proc is not None:
                with contextlib.suppress(ProcessLookupError):
                    target.proc.send_signal(signal.SIGKILL)
                self._kills.append(KillRecord(name, planned, round(self._run_s(), 4)))
                # A killed process runs no more code: the standby need not wait for the
                # kernel to finish tearing it down (tens of ms) before it takes over.
                if self.restart and target.role == "controller" and self._toml is not None:
                    self._take_over(target.proc, -signal.SIGKILL, self._toml)

    def _node_env(self) -> dict[str, str]:
        return node_env()

    def _spawn(self, role: str, index: int, toml: Path) -> _Child:
        assert self.workdir is not None
        c = _Child(role, index)
        journal = self.workdir / f"{c.name}.mcap"
        if self.threads:
            node = NODES[role](self.setup, self.bus, index, journal, self.speed)
            if self._ring is not None:
                node.keys = self._ring.restrict(node.links())

            def done(t: Task, node: Node = node, c: _Child = c) -> None:
                c.error = t.error
                c.thread_diverged = getattr(node, "diverged", None) is not None

            if self._sched is None:
                self._sched = Scheduler()
            task = self._sched.add(c.name, node.body(c.stop), c.stop, done,
                                   background=role == "logger")  # fmt: skip
            node.cpu_s = lambda t=task: t.cpu_ns / 1e9  # type: ignore[method-assign]
            c.task = task
            return c
        c.stderr_path = self.workdir / f"{c.name}.stderr"
        args = [
            "node", role, str(toml),
            "--index", str(index), "--bus-json", self.bus.to_json(),
            "--journal", str(journal), "--speed", repr(self.speed),
            "--rt-priority", str(_priority_of(role, self.rt_priority)),
            *self._key_args(c.name, [(role, index)]),
        ]  # fmt: skip
        c.proc = self._start(args, c.stderr_path, c.name)
        return c

    def _start(
        self, args: list[str], stderr_path: Path, name: str, stdin_pipe: bool = False
    ) -> subprocess.Popen[bytes] | ForkedProcess:
        """A node process running ``nvsc ARGS``: forked from the fork server if there is
        one, else started from scratch."""
        env = self._node_env()
        if self._forks is not None:
            return self._forks.spawn(["nvsc", *args], env, stderr_path, name=name,
                                     stdin_pipe=stdin_pipe)  # fmt: skip
        with stderr_path.open("wb") as err:
            return subprocess.Popen(
                [sys.executable, "-m", "nvsc_cli", *args],
                stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, stderr=err, env=env,
                start_new_session=True, preexec_fn=detach_child,  # only prctl and a signal mask
            )  # fmt: skip

    def _start_fork_server(self, toml: Path) -> None:
        """Start the run's fork server, forked from this process's warm parent where it can
        be; without one (it failed) nodes start from scratch."""
        assert self.workdir is not None
        args = ["node-server", str(toml), "--bus-json", self.bus.to_json()]
        env, err = self._node_env(), self.workdir / "node-server.stderr"
        parent = warm_parent(env)
        if parent is not None:
            try:
                self._forks = ForkServer(["nvsc", *args], env, err, via=parent)
                self._spawned_by = "fork server"
                return
            except ForkServerError as exc:
                if parent.alive:  # the run's server itself failed: so would one of its own
                    self._spawned_by = f"exec ({exc})"
                    return
                # the parent failed: a server of its own, which says why if it fails
        try:
            self._forks = ForkServer([sys.executable, "-m", "nvsc_cli", *args], env, err)
            self._spawned_by = "fork server"
        except ForkServerError as exc:
            self._spawned_by = f"exec ({exc})"

    def _spawn_host(self, group: list[tuple[str, int]], toml: Path) -> list[_Child]:
        """One host process (``nvsc node host``) for the nodes of ``group``."""
        assert self.workdir is not None
        names = [_name(r, i) for r, i in group]
        host = f"host-{names[0]}"
        stderr_path = self.workdir / f"{host}.stderr"
        args = [
            "node", "host", str(toml),
            "--nodes", ",".join(names), "--bus-json", self.bus.to_json(),
            "--journal-dir", str(self.workdir), "--speed", repr(self.speed),
            "--rt-priority", str(self.rt_priority), *self._key_args(host, group),
        ]  # fmt: skip
        for name in names:  # a kept journal directory's old statuses are not this run's
            (self.workdir / f"{name}.exit").unlink(missing_ok=True)
        proc = self._start(args, stderr_path, host)
        out = []
        for role, index in group:
            c = _Child(role, index)
            c.proc, c.stderr_path = proc, stderr_path
            c.exit_path = self.workdir / f"{c.name}.exit"
            out.append(c)
        return out

    def _await_hellos(self, hellos: _Hellos) -> None:
        want = {(c.role, c.index) for c in self.children}
        give_up = time.monotonic() + HELLO_TIMEOUT_S
        while True:
            missing = want - hellos.heard()
            sb = self._standby
            if sb is not None and sb.ready_path is not None and not sb.ready_path.exists():
                missing = missing | {("standby", 1)}
                if not sb.alive():
                    tail = "\n  ".join(sb.stderr_tail()) or "(no stderr)"
                    raise RunError(f"the standby controller exited before the start:\n  {tail}")
            if not missing:
                return
            for c in self.children:
                if not c.alive():
                    tail = "\n  ".join(c.stderr_tail()) or "(no stderr)"
                    raise RunError(
                        f"node {c.name} exited before the start (code {c.returncode()}):\n  {tail}"
                    )
            if self._interrupt.is_set():
                raise RunError("interrupted before the start")
            if time.monotonic() > give_up:
                names = ", ".join(sorted(_name(*m) for m in missing))
                raise RunError(f"not heard within {HELLO_TIMEOUT_S:.0f} s: {names}")
            time.sleep(0.05)

    def _watch(self, t0_unix_ns: int, dead: list[DeadNode]) -> None:
        end_s = self.setup.n_ticks * self.setup.period_ns / 1e9
        grace_s = 10.0 + 2.0 * self.setup.period_ns / 1e9
        reported: set[str] = set()
        pending = sorted((k.t_ns / 1e9, k.node) for k in self.setup.kills)
        last_progress = 0.0
        while True:
            run_s = (time.time_ns() - t0_unix_ns) / 1e9 * self.speed
            self._kill_due(run_s, pending)
            if self.progress is not None and time.monotonic() - last_progress >= 0.1:
                last_progress = time.monotonic()
                self.progress(min(max(run_s, 0.0), end_s))
            with self._lock:
                children = [c for c in self.children if c.role != "standby"]
            if self.restart:
                time.sleep(0.02)  # the reaper may be handing over right now
            for c in children:
                if c.name in reported or c.alive() or c.replaced:
                    continue
                rc = c.returncode()
                if c.diverged():
                    # A runaway ends the run: every node stops now, as a simulation does.
                    self._stopped_by = StopRecord(c.name, max(0.0, run_s))
                    return
                if rc != 0:
                    dead.append(DeadNode(c.name, rc, c.stderr_tail()))
                reported.add(c.name)
            if all(not c.alive() for c in children):
                return
            if self._interrupt.is_set():
                return
            if run_s > end_s + grace_s * self.speed:
                return
            nxt = (pending[0][0] - run_s) / self.speed if pending else 0.1
            time.sleep(min(0.1, max(0.001, nxt)))

    def _shutdown(self, dead: list[DeadNode], started: bool) -> None:
        with self._lock:
            self._shutting_down = True
            if self._standby is not None:
                self.children.append(self._standby)
                self._standby = None
        signalled: set[int] = set()
        for c in self.children:
            c.terminate(signal_proc=id(c.proc) not in signalled)
            signalled.add(id(c.proc))
        give_up = time.monotonic() + 10.0
        for c in self.children:
            if c.proc is not None:
                try:
                    c.proc.wait(max(0.1, give_up - time.monotonic()))
                except subprocess.TimeoutExpired:
                    c.kill()
                    c.proc.wait(5.0)
            elif c.task is not None:
                c.task.wait(max(0.1, give_up - time.monotonic()))
        if not started:
            return
        named = {d.name for d in dead}
        for c in self.children:
            if c.remote is not None and c.alive() and c.name not in named:
                # Never said it finished: it died, hung, or its last hello was lost.
                dead.append(DeadNode(c.name, None, ["remote node: no FINISHED hello by the "
                                                    "end of the run"]))  # fmt: skip
                continue
            rc = c.returncode()
            if c.role == "standby" or c.replaced:
                continue
            if c.diverged():
                continue
            if c.name not in named and rc not in (0, None) and not self._interrupt.is_set():
                dead.append(DeadNode(c.name, rc, c.stderr_tail()))


def check_layout(setup: RunSetup) -> None:
    """Refuse, naming the key, what a bus run cannot do in the scenario's ``bus.layout``:
    a state link attacked towards one controller on the shared channels."""
    for i, link in enumerate(setup.scenario.dos.links):
        if link.receiver and setup.scenario.bus.layout == "shared":
            raise ConfigError(
                f"scenario {setup.scenario.scenario.name}", f"dos.links.{i}.receiver",
                "attacking one controller's reception needs bus.layout = per-vehicle (or "
                "auto): on the shared channel every controller that listens to vehicle "
                f"{link.vehicle} hears the same frames, which the DoS proxy forwards or drops "
                "for all of them",
            )  # fmt: skip


def journal_paths(workdir: Path) -> dict[str, Path]:
    """Every node journal of a run directory, by node name (``controller-2.r1``: a restart)."""
    return {p.stem: p for p in sorted(workdir.glob("*.mcap"))}


def run_log_meta(run: dict[str, Any]) -> dict[str, str]:
    """The run log's ``run`` metadata from a run directory's ``run.json``."""
    return {
        "transport": str(run.get("transport", "")),
        "speed": str(run.get("speed", "")),
        "interface": str(run.get("interface", "")),
        "dead_nodes": ",".join(run.get("dead_nodes", [])),
        "kills": json.dumps(run.get("kills", [])),
        "restarts": json.dumps(run.get("restarts", [])),
        "can_id_map": json.dumps(run.get("can_id_map", [])),
        "bus": json.dumps(run.get("bus", {})),
        "remote": ",".join(run.get("remote", [])),
        "placement": str(run.get("placement", "")),
        "clock_offsets": json.dumps(run.get("clock_offsets", {})),
        "t0_unix_ns": str(int(run.get("t0_unix_ns", 0))),
    }


def install_signal_handlers(sup: Supervisor) -> SignalRelay:
    """Route SIGINT and SIGTERM to :meth:`Supervisor.interrupt` (through a relay: a handler
    must not take the lock of an event the main thread may be setting)."""
    return SignalRelay(lambda _signum: sup.interrupt())


def restore_signal_handlers(old: SignalRelay) -> None:
    """Undo :func:`install_signal_handlers`."""
    old.restore()


__all__ = [
    "DeadNode",
    "KillRecord",
    "Restart",
    "RunError",
    "RunOutcome",
    "Supervisor",
    "node_names",
]
