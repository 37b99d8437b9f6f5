"""A fork server for node processes: nodes forked from one process that has already
imported and warmed everything they run (numpy, scipy, numba's kernels, cantools' codecs,
the transports).

A node started from scratch spends about 0.8 s of CPU on imports and on loading its jitted
code before it can say hello; the 13 processes of a five-follower run at ``--placement
node`` kept two cores busy for 8 s before the start. Forked from a warm server a node
starts in milliseconds, and a standby controller is ready at once.

The server (:func:`serve`, in ``nvsc node-server``) forks only while it is single-threaded
(checked before every fork: a fork copies one thread, and a lock another thread held would
stay locked in the child). It talks to its client (:class:`ForkServer`, in the supervisor)
over a Unix ``SOCK_SEQPACKET`` socket pair, one JSON object per message:

- client to server: ``{"argv": [...], "env": {...}, "stderr": PATH, "name": NAME}``, with
  the child's standard input (a pipe's read end) passed along as ``SCM_RIGHTS`` if any;
- server to client: ``{"ready": true}`` once warm, ``{"pid": N}`` or ``{"error": TEXT}`` for
  each request in order, and ``{"exit": N, "code": C}`` when a child ends (``C`` as
  :attr:`subprocess.Popen.returncode` has it: negative for a signal).

The children are the server's. When the client closes its end the server sends SIGTERM
to the children still running and reports their statuses before it ends; if the server
dies, they get SIGTERM as their parent-death signal, and finish their journals as a node
does when its supervisor dies (their statuses are then lost: reported as 1).

A run's server is itself forked, where it can be, from a **warm parent**
(:func:`warm_parent`): ``nvsc node-server`` without a scenario, a server that has imported
and warmed what every run needs (numba's cached kernels take a fresh interpreter about a
second to load) and forks one run's server per request, its socket passed as the child's
standard input. A process that starts several runs (a test session, ``--speed auto``, the
fault and soak campaigns) keeps one warm parent; ``nvsc run`` starts it before it builds its
own set-up, so the two overlap.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import importlib
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from nvsc.errors import NvscError

if TYPE_CHECKING:
    from nvsc.runtime.busspec import BusSpec
    from nvsc.setup import RunSetup

#: Largest message (bytes): a request carries a node's command line and environment.
MAX_MESSAGE = 1 << 20
#: How long the client waits for the server to be warm (s).
READY_TIMEOUT_S = 120.0

_PR_SET_NAME, _PR_SET_PDEATHSIG = 15, 1


class ForkServerError(NvscError):
    """The fork server could not be started, or failed a request."""


def detach_child() -> None:  # pragma: no cover - runs in a child before it runs its node
    """What every node process does first, forked or started: SIGTERM when its parent
    dies, normal scheduling, Ctrl-C left to the supervisor."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    # A child forked by a real-time thread (the watch loop, the reaper) would inherit
    # SCHED_FIFO: a standby importing numpy at the nodes' priority held a core for a second
    # and stalled the run. Each node sets its own priority (--rt-priority) once loaded.
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _set_name(name: str) -> None:  # pragma: no cover - runs in a child
    """The process's name (``/proc/PID/comm``, what ``ps`` and ``top`` show)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_NAME, name.encode()[:15])


def threads_of_this_process() -> int:
    """Native threads of this process (Linux ``/proc``; 1 where that cannot be read)."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return 1


def _send(sock: socket.socket, msg: dict[str, Any], fds: list[int] | None = None) -> None:
    data = json.dumps(msg).encode()
    if fds:
        socket.send_fds(sock, [data], fds)
    else:
        sock.send(data)


# -- the server ------------------------------------------------------------------------


def preload(setup: RunSetup, *buses: BusSpec) -> None:
    """What the server does once so that no child has to: import the buses' transports (and
    python-can's interface modules, which it imports when a bus of one opens), warm the
    run's kernels and codecs, and take what it holds out of the cyclic collector (a
    collection would write to every shared page and undo the copy-on-write sharing)."""
    import gc

    from nvsc.runtime.nodes import warm_up

    for bus in buses:
        if bus.transport == "can":
            importlib.import_module("transport.can_bus")
            with contextlib.suppress(ImportError):
                importlib.import_module(f"can.interfaces.{bus.can_interface}")
        else:
            importlib.import_module("transport.zenoh_bus")
    warm_up(setup)
    gc.collect()
    gc.freeze()


def preload_any() -> None:
    """What a warm parent does once: import every transport and python-can interface a run
    opens here, and warm the kernels and codecs (on the default scenario: the jitted code
    is typed by its arrays, not by a scenario's values)."""
    from nvsc.runtime.busspec import BusSpec
    from nvsc.setup import build_setup
    from scenarios import DEFAULT_SCENARIO, load_scenario

    preload(
        build_setup(load_scenario(DEFAULT_SCENARIO, env={})),
        BusSpec.local("zenoh"),
        *(BusSpec.local("can", iface) for iface in ("udp_multicast", "virtual")),
    )


def serve(sock: socket.socket, run_child: Callable[[list[str]], int]) -> None:
    """Serve fork requests on ``sock`` until the client closes it.

    ``run_child(argv)`` runs in each child (its standard streams, environment and session
    set up as the request says) and returns its exit status.
    """
    if threads_of_this_process() != 1:
        _send(sock, {"error": f"the server has {threads_of_this_process()} threads; it "
                              "forks only with one"})  # fmt: skip
        return
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes the selector through wake_w
    signal.set_wakeup_fd(wake_w)
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    sel.register(wake_r, selectors.EVENT_READ)
    _send(sock, {"ready": True})
    open_ = True
    children: set[int] = set()
    try:
        while open_:
            for key, _ in sel.select():
                if key.fileobj == wake_r:
                    with contextlib.suppress(BlockingIOError):
                        os.read(wake_r, 4096)
                    continue
                try:
                    data, fds, _flags, _addr = socket.recv_fds(sock, MAX_MESSAGE, 1)
                except OSError:
                    data, fds = b"", []
                if not data:
                    open_ = False
                    break
                pid = _serve_one(sock, data, fds, run_child, (wake_r, wake_w, sel.fileno()))
                if pid is not None:
                    children.add(pid)
            _reap(sock, children)
        # The client is done (or gone): what still runs is asked to stop, and its status
        # reported while the client still reads.
        for pid in children:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGTERM)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        while children:
            try:
                pid, status = os.waitpid(-1, 0)
            except ChildProcessError:
                break
            children.discard(pid)
            with contextlib.suppress(OSError):
                _send(sock, {"exit": pid, "code": os.waitstatus_to_exitcode(status)})
    finally:
        signal.set_wakeup_fd(-1)
        sel.close()
        os.close(wake_r)
        os.close(wake_w)


def _reap(sock: socket.socket, children: set[int]) -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        children.discard(pid)
        with contextlib.suppress(OSError):
            _send(sock, {"exit": pid, "code": os.waitstatus_to_exitcode(status)})


def _serve_one(
    sock: socket.socket, data: bytes, fds: list[int],
    run_child: Callable[[list[str]], int], own: tuple[int, ...],
) -> int | None:  # fmt: skip
    """Fork the child ``data`` asks for; its pid (``None``: the request was refused)."""
    try:
        req = json.loads(data)
        argv, env = list(req["argv"]), dict(req["env"])
        stderr_path, name = str(req["stderr"]), str(req.get("name", ""))
        cwd = req.get("cwd")
        n_threads = threads_of_this_process()
        if n_threads != 1:
            raise ForkServerError(f"the server has {n_threads} threads: it will not fork")
        err_fd = os.open(stderr_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    except (ValueError, KeyError, TypeError, OSError, ForkServerError) as exc:
        for fd in fds:
            os.close(fd)
        _send(sock, {"error": f"{type(exc).__name__}: {exc}"})
        return None
    for f in (sys.stdout, sys.stderr):
        f.flush()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child; coverage cannot follow it
        code = 1
        try:
            signal.set_wakeup_fd(-1)
            for sig in (signal.SIGCHLD, signal.SIGTERM):
                signal.signal(sig, signal.SIG_DFL)
            # Opened while the socket still holds its descriptor: a server whose socket is its
            # standard input (one forked from a warm parent) would otherwise get /dev/null as
            # descriptor 0, and the dup2 below would put its child's stdin on stdout.
            null = os.open(os.devnull, os.O_RDWR)
            sock.close()
            for fd in own:
                os.close(fd)
            os.setsid()
            detach_child()
            _set_name(name)
            if cwd is not None:
                os.chdir(str(cwd))
            os.dup2(fds[0] if fds else null, 0)
            os.dup2(null, 1)
            os.dup2(err_fd, 2)
            for fd in {null, err_fd, *fds}:
                if fd > 2:
                    os.close(fd)
            os.environ.clear()
            os.environ.update(env)
            sys.argv = argv
            code = run_child(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except BaseException:  # whatever ends the child is reported, then it exits
            traceback.print_exc()
        finally:
            with contextlib.suppress(Exception):
                sys.stdout.flush()
                sys.stderr.flush()
            os._exit(code)
    os.close(err_fd)
    for fd in fds:
        os.close(fd)
    _send(sock, {"pid": pid})
    return pid


# -- the client ------------------------------------------------------------------------


@dataclass(eq=False)
class ForkedProcess:
    """A node process forked by the server: what the supervisor uses of
    :class:`subprocess.Popen` (``pid``, ``stdin``, ``poll``, ``wait``, ``send_signal``,
    ``kill``, ``returncode``)."""

    pid: int
    stdin: IO[bytes] | None = None
    returncode: int | None = None
    _done: threading.Event = field(default_factory=threading.Event, repr=False)

    def _ended(self, code: int) -> None:
        self.returncode = code
        self._done.set()

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._done.wait(timeout):
            raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:  # an ended child's pid may be another process's now
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The supervisor's side: starts the server and forks node processes from it.

    Parameters
    ----------
    cmd
        The server's command line (it gets ``--fd N``, its end of the socket, appended).
    env
        The server's environment (the nodes' own comes with each request).
    stderr_path
        Where the server's standard error goes.
    """

    def __init__(
        self, cmd: list[str], env: dict[str, str], stderr_path: Path, *,
        via: ForkServer | None = None, wait: bool = True, keep_stderr: bool = True,
    ) -> None:  # fmt: skip
        """``via``: fork the server from that warm parent (``cmd`` is then its command line
        as ``nvsc`` sees it, without the interpreter); ``wait=False``: return at once, and
        wait for the server to be ready at the first :meth:`spawn`; ``keep_stderr=False``:
        remove ``stderr_path`` once the server is ready (it says why it failed to start
        there; a file that outlived a killed process would be left behind)."""
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = ours
        self.stderr_path = stderr_path
        self._lock = threading.Lock()  # the children and early exits
        self._requests = threading.Lock()  # one request and its reply at a time
        self._replies: list[dict[str, Any]] = []
        self._reply = threading.Condition()
        self._children: dict[int, ForkedProcess] = {}
        self._early: dict[int, int] = {}  # exits heard before their pid reply was handled
        self._closed = False
        self._ready = False
        self._keep_stderr = keep_stderr
        self._reader: threading.Thread | None = None
        self.proc: subprocess.Popen[bytes] | ForkedProcess
        try:
            if via is not None:
                # Its end of the socket becomes the server's standard input.
                self.proc = via.spawn([*cmd, "--fd", "0"], env, stderr_path,
                                      name="node-server", pass_fd=theirs.fileno())  # fmt: skip
            else:
                with stderr_path.open("wb") as err:
                    self.proc = subprocess.Popen(
                        [*cmd, "--fd", str(theirs.fileno())], pass_fds=(theirs.fileno(),),
                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                        env=env, start_new_session=True, preexec_fn=detach_child,
                    )  # fmt: skip
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        if wait:
            self._await_ready()

    def _await_ready(self) -> None:
        """Wait for the server's first message (it is warm), once."""
        if self._ready:
            return
        self._sock.settimeout(READY_TIMEOUT_S)
        try:
            first = self._recv()
        except TimeoutError:
            first = {"error": f"not ready within {READY_TIMEOUT_S:.0f} s"}
        except OSError as exc:
            first = {"error": str(exc)}
        self._sock.settimeout(None)
        if first is None or not first.get("ready"):
            self.proc.kill()
            self.proc.wait()
            self._closed = True
            self._sock.close()
            why = first.get("error") if first else self._stderr_tail()
            raise ForkServerError(f"the node fork server did not start: {why}")
        self._ready = True
        if not self._keep_stderr:
            self.stderr_path.unlink(missing_ok=True)  # the server keeps writing to it, unnamed
        self._reader = threading.Thread(target=self._read, name="forkserver", daemon=True)
        self._reader.start()

    @property
    def alive(self) -> bool:
        """Whether the server still takes requests."""
        return not self._closed and self.proc.poll() is None

    def _stderr_tail(self) -> str:
        try:
            lines = self.stderr_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            lines = []
        return lines[-1] if lines else f"exit code {self.proc.poll()}"

    def _recv(self) -> dict[str, Any] | None:
        data = self._sock.recv(MAX_MESSAGE)
        if not data:
            return None
        msg = json.loads(data)
        assert isinstance(msg, dict)
        return msg

    def _read(self) -> None:
        while True:
            try:
                msg = self._recv()
            except OSError:
                msg = None
            if msg is None:
                break
            if "exit" in msg:
                with self._lock:
                    child = self._children.pop(int(msg["exit"]), None)
                    if child is None:
                        self._early[int(msg["exit"])] = int(msg["code"])
                if child is not None:
                    child._ended(int(msg["code"]))
                continue
            with self._reply:
                self._replies.append(msg)
                self._reply.notify_all()
        # The server is gone (it ended, or was killed): its children got SIGTERM from
        # their parent-death signal; their exit statuses went with it.
        with self._reply:
            self._closed = True
            self._reply.notify_all()
        threading.Thread(target=self._orphans, daemon=True).start()

    def _orphans(self) -> None:
        """Mark the children of a server that died as ended (status 1) once they are."""
        while True:
            with self._lock:
                left = list(self._children.items())
            if not left:
                return
            for pid, child in left:
                if not _exists(pid):
                    with self._lock:
                        self._children.pop(pid, None)
                    child._ended(1)
            time.sleep(0.05)

    def spawn(
        self, argv: list[str], env: dict[str, str], stderr_path: Path, *, name: str = "",
        stdin_pipe: bool = False, pass_fd: int | None = None,
    ) -> ForkedProcess:  # fmt: skip
        """Fork a process that runs ``argv`` (the node's command line, as it would be
        started with ``python -m nvsc_cli``) with ``env``, its standard error to
        ``stderr_path`` and, with ``stdin_pipe``, its standard input from a pipe (the
        returned process's ``stdin``), or with ``pass_fd``, that descriptor (the caller's
        stays open)."""
        r = w = None
        if stdin_pipe:
            r, w = os.pipe()
        # The child works where this process does (a warm parent started elsewhere would
        # otherwise lend it its own directory, and relative paths would land there).
        req = {"argv": argv, "env": env, "stderr": str(stderr_path), "name": name,
               "cwd": os.getcwd()}  # fmt: skip
        fds = [r] if r is not None else ([pass_fd] if pass_fd is not None else None)
        try:
            with self._requests:
                self._await_ready()
                if self._closed:
                    raise ForkServerError("the node fork server has ended")
                try:
                    _send(self._sock, req, fds)
                except OSError as exc:
                    raise ForkServerError(f"the node fork server: {exc}") from exc
                with self._reply:
                    while not self._replies and not self._closed:
                        self._reply.wait()
                    if not self._replies:
                        raise ForkServerError("the node fork server ended: "
                                              + self._stderr_tail())  # fmt: skip
                    reply = self._replies.pop(0)
            if "pid" not in reply:
                raise ForkServerError(f"the node fork server: {reply.get('error')}")
            pid = int(reply["pid"])
            child = ForkedProcess(pid, os.fdopen(w, "wb") if w is not None else None)
            w = None
            with self._lock:
                code = self._early.pop(pid, None)
                if code is None:
                    self._children[pid] = child
            if code is not None:
                child._ended(code)
            return child
        finally:
            if r is not None:
                os.close(r)
            if w is not None:
                os.close(w)

    def close(self) -> None:
        """End the server (a child still running gets SIGTERM; its status still comes)
        and wait for it."""
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_WR)
        if self._reader is None:  # never ready (still warming): it has forked nothing
            self.proc.kill()
        try:
            self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self._reader is not None:
            self._reader.join(5.0)
        self._closed = True
        self._sock.close()


#: This process's warm parents, by the part of their environment that shapes what they load
#: (:func:`_parent_key`).
_PARENTS: dict[tuple[tuple[str, str], ...], ForkServer] = {}
_PARENT_LOCK = threading.Lock()
#: Variables read as a parent imports and warms (the rest each request sets in its child).
_LOAD_VARS = ("PYTHON", "OPENBLAS_", "OMP_", "MKL_", "NUMBA_", "LD_", "VIRTUAL_ENV")


def _parent_key(env: dict[str, str]) -> tuple[tuple[str, str], ...]:
    return tuple(sorted((k, v) for k, v in env.items() if k.startswith(_LOAD_VARS) or k == "PATH"))


def warm_parent(env: dict[str, str]) -> ForkServer | None:
    """This process's warm parent for run servers with environment ``env``, started if
    there is none for it (or the one there has ended); ``None`` in a thread other than the
    main one.

    Parents are told apart by what their imports and warm-up read (``PYTHON*``,
    ``OPENBLAS_*``, ``NUMBA_*``, ``PATH``, ...): the rest of ``env`` each request sets in its
    child, so runs whose environments differ elsewhere (pytest's per-test variables) share
    one. A parent-death signal follows the thread that started the process, so a parent
    started by a thread that ends would take the runs it serves with it: only the main
    thread starts or uses one. It is not waited for here (``nvsc run`` goes on with its
    set-up); the first server forked from it waits. Parents end when this process does.
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    key = _parent_key(env)
    with _PARENT_LOCK:
        have = _PARENTS.get(key)
        if have is not None:
            if have.alive:
                return have
            del _PARENTS[key]
            _close_parent(have)
        fd, name = tempfile.mkstemp(prefix="nvsc-node-parent-", suffix=".stderr")
        os.close(fd)
        err = Path(name)
        try:
            parent = ForkServer([sys.executable, "-m", "nvsc_cli", "node-server"], env, err,
                                wait=False, keep_stderr=False)  # fmt: skip
        except OSError:
            err.unlink(missing_ok=True)
            return None
        _PARENTS[key] = parent
        return parent


def close_warm_parent() -> None:
    """End this process's warm parents (the runs they forked have ended)."""
    with _PARENT_LOCK:
        for parent in _PARENTS.values():
            _close_parent(parent)
        _PARENTS.clear()


atexit.register(close_warm_parent)


def _close_parent(parent: ForkServer) -> None:
    with contextlib.suppress(OSError, ForkServerError):
        parent.close()
    parent.stderr_path.unlink(missing_ok=True)


def _exists(pid: int) -> bool:
    """Whether process ``pid`` still runs (a zombie does not)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return False
