"""The fork server: children get the streams, environment, session and name asked for;
their exit statuses (and signals) come back as subprocess.Popen reports them; a server
that is not single-threaded refuses to fork; its end sends SIGTERM to what still runs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from nvsc.runtime.forkserver import ForkServer, ForkServerError

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")

#: A server whose children do what their argv says (instead of running a node).
SERVER = r"""
import os, signal, socket, sys, threading
from nvsc.runtime.forkserver import serve

def child(argv):
    what = argv[1]
    if what == "exit":
        return int(argv[2])
    if what == "stdin-to-stderr":
        sys.stderr.write(sys.stdin.readline())
        return 0
    if what == "env":
        sys.stderr.write(os.environ.get("NVSC_TEST_X", "-"))
        return 0
    if what == "cwd":
        sys.stderr.write(os.getcwd())
        return 0
    if what == "who":
        with open("/proc/self/comm") as f:
            sys.stderr.write(f"{f.read().strip()} {os.getsid(0) == os.getpid()} {sys.argv[1]}")
        return 0
    if what == "raise":
        raise RuntimeError("boom")
    if what == "wait-term":
        signal.signal(signal.SIGTERM, lambda *_: os._exit(7))
        sys.stderr.write("waiting\n")
        sys.stderr.flush()
        while True:
            signal.pause()
    return 2

if "--thread" in sys.argv:
    threading.Thread(target=lambda: threading.Event().wait(), daemon=True).start()
serve(socket.socket(fileno=int(sys.argv[-1])), child)
"""


def _server(tmp_path: Path, *extra: str) -> ForkServer:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return ForkServer([sys.executable, "-c", SERVER, *extra], env, tmp_path / "server.stderr")


def _wait_for_text(path: Path, proc: object, text: str) -> None:
    """Wait until ``path`` holds ``text`` (the child wrote it) or the child ended; the
    bound is a guard against hanging, not a claim of speed."""
    import time

    give_up = time.monotonic() + 60.0
    while text not in path.read_text() and proc.poll() is None:  # type: ignore[attr-defined]
        assert time.monotonic() < give_up, f"the child never wrote {text!r}"
        time.sleep(0.01)


def test_children_get_what_they_ask_for_and_report_their_exit(tmp_path: Path) -> None:
    fs = _server(tmp_path)
    try:
        env = {**os.environ, "NVSC_TEST_X": "forty-two"}
        err = {k: tmp_path / f"{k}.stderr" for k in ("exit", "env", "who", "stdin", "raise")}
        p = fs.spawn(["nvsc", "exit", "3"], env, err["exit"])
        assert p.wait(30) == 3 and p.returncode == 3 and p.poll() == 3
        p = fs.spawn(["nvsc", "env"], env, err["env"])
        assert p.wait(30) == 0 and err["env"].read_text() == "forty-two"
        p = fs.spawn(["nvsc", "who"], env, err["who"], name="plant-2")
        assert p.wait(30) == 0 and err["who"].read_text() == "plant-2 True who"
        p = fs.spawn(["nvsc", "stdin-to-stderr"], env, err["stdin"], stdin_pipe=True)
        assert p.stdin is not None
        p.stdin.write(b'{"index": 2}\n')
        p.stdin.flush()
        assert p.wait(30) == 0 and err["stdin"].read_text() == '{"index": 2}\n'
        p = fs.spawn(["nvsc", "raise"], env, err["raise"])
        assert p.wait(30) == 1 and "RuntimeError: boom" in err["raise"].read_text()
    finally:
        fs.close()


def test_a_killed_child_reports_the_signal_as_popen_does(tmp_path: Path) -> None:
    fs = _server(tmp_path)
    try:
        err = tmp_path / "c.stderr"
        p = fs.spawn(["nvsc", "wait-term"], dict(os.environ), err)
        _wait_for_text(err, p, "waiting")
        with pytest.raises(subprocess.TimeoutExpired):
            p.wait(0.01)
        p.kill()
        assert p.wait(30) == -signal.SIGKILL
        p.kill()  # an ended child is not signalled again (its pid may be another's)
        q = fs.spawn(["nvsc", "wait-term"], dict(os.environ), err)
        _wait_for_text(err, q, "waiting")
        q.terminate()
        assert q.wait(30) == 7
    finally:
        fs.close()


def test_the_servers_end_sends_sigterm_to_what_still_runs(tmp_path: Path) -> None:
    fs = _server(tmp_path)
    err = tmp_path / "c.stderr"
    p = fs.spawn(["nvsc", "wait-term"], dict(os.environ), err)
    _wait_for_text(err, p, "waiting")
    fs.close()
    assert p.wait(30) == 7  # its parent-death signal: SIGTERM


def test_a_server_with_more_than_one_thread_does_not_fork(tmp_path: Path) -> None:
    with pytest.raises(ForkServerError, match="threads; it forks only with one"):
        _server(tmp_path, "--thread")


def test_a_server_that_cannot_start_says_why(tmp_path: Path) -> None:
    with pytest.raises(ForkServerError, match="did not start"):
        ForkServer([sys.executable, "-c", "import sys; sys.exit(5)"], dict(os.environ),
                   tmp_path / "s.stderr")  # fmt: skip


def test_children_of_a_killed_server_get_sigterm_and_are_reported_ended(tmp_path: Path) -> None:
    fs = _server(tmp_path)
    err = tmp_path / "c.stderr"
    p = fs.spawn(["nvsc", "wait-term"], dict(os.environ), err)
    _wait_for_text(err, p, "waiting")
    fs.proc.kill()
    assert p.wait(30) == 1  # its status went with the server
    try:  # it is gone, or a zombie its new parent has not reaped: not left running
        state = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        state = "gone"
    assert state in ("gone", "Z", "X"), state
    with pytest.raises(ForkServerError, match="ended"):
        fs.spawn(["nvsc", "exit", "0"], dict(os.environ), err)
    fs.close()


def _run_server_via(parent: ForkServer, tmp_path: Path, env: dict[str, str]) -> ForkServer:
    """A run's server (``nvsc node-server SCENARIO``) forked from ``parent``."""
    from nvsc.runtime.busspec import BusSpec
    from scenarios import dump_toml, load_scenario

    toml = tmp_path / "s.toml"
    toml.write_text(dump_toml(load_scenario("paper-nodos", (), env={})))
    args = [
        "nvsc",
        "node-server",
        str(toml),
        "--bus-json",
        BusSpec.local("can", "virtual").to_json(),
    ]
    return ForkServer(args, env, tmp_path / "node-server.stderr", via=parent)


def test_a_warm_parent_forks_run_servers_whose_children_report_their_exit(tmp_path: Path) -> None:
    """The chain a run uses: this process, its warm parent, the run's server forked from it
    (its socket passed as standard input), and a child of that server running an ``nvsc``
    command line; the child's exit status comes back, and a second run's server comes
    from the same parent."""
    from nvsc.runtime import forkserver

    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    parent = forkserver.warm_parent(env)
    try:
        assert parent is not None and forkserver.warm_parent(dict(env)) is parent
        for run in ("a", "b"):
            (tmp_path / run).mkdir()
            fs = _run_server_via(parent, tmp_path / run, env)
            try:
                assert isinstance(fs.proc, forkserver.ForkedProcess)  # the parent's child
                ok = fs.spawn(["nvsc", "scenarios"], env, tmp_path / run / "ok.stderr")
                bad = fs.spawn(["nvsc", "scenarios", "show", "no-such-scenario"], env,
                               tmp_path / run / "bad.stderr")  # fmt: skip
                assert ok.wait(60) == 0
                assert bad.wait(60) == 2  # a bad argument, in one line
                # A warm parent's standard error file goes once it is ready (a kill of this
                # process, which skips its exit handlers, would leave it behind).
                assert not parent.stderr_path.exists()
                assert "no-such-scenario" in (tmp_path / run / "bad.stderr").read_text()
            finally:
                fs.close()
            assert fs.proc.wait(30) == 0  # the run's server ended when its client did
        assert forkserver.warm_parent(env) is parent and parent.alive
    finally:
        forkserver.close_warm_parent()
    assert not parent.alive


def test_a_warm_parent_that_died_is_replaced_and_one_serves_any_other_environment(
    tmp_path: Path,
) -> None:
    """A dead parent is replaced. Environments that differ only where each request sets the
    child's own (pytest's per-test variables, NVSC_*) share a parent; one that differs in
    what imports read (OPENBLAS_NUM_THREADS) gets its own, and the first stays up (it may
    serve a run still going)."""
    from nvsc.runtime import forkserver

    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    try:
        first = forkserver.warm_parent(env)
        assert first is not None
        first.proc.kill()
        assert first.proc.wait(30) == -signal.SIGKILL
        second = forkserver.warm_parent(env)
        assert second is not None and second is not first
        fs = _run_server_via(second, tmp_path, env)  # it works
        fs.close()
        assert forkserver.warm_parent({**env, "PYTEST_CURRENT_TEST": "x", "NVSC_X": "1"}) is second
        third = forkserver.warm_parent({**env, "OPENBLAS_NUM_THREADS": "2"})
        assert third is not None and third is not second and second.alive
    finally:
        forkserver.close_warm_parent()
    assert not second.alive


def test_children_of_a_server_on_standard_input_get_their_streams_right(tmp_path: Path) -> None:
    """A server whose socket is its standard input (as one forked from a warm parent): a
    child with a stdin pipe still has /dev/null as its stdout, not the pipe."""
    import socket

    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    code = (SERVER.replace("serve(socket.socket(fileno=int(sys.argv[-1])), child)",
                           "serve(socket.socket(fileno=0), child)")
            .replace('    if what == "env":', '    if what == "stdout":\n'
                     '        os.write(1, b"x")\n        return 0\n    if what == "env":'))  # fmt: skip
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    server = subprocess.Popen([sys.executable, "-c", code], stdin=theirs.fileno(), env=env)
    theirs.close()
    try:
        import json

        assert json.loads(ours.recv(4096)) == {"ready": True}
        r, w = os.pipe()
        req = {"argv": ["nvsc", "stdout"], "env": env, "stderr": str(tmp_path / "c.stderr")}
        socket.send_fds(ours, [json.dumps(req).encode()], [r])
        os.close(r)
        pid = json.loads(ours.recv(4096))["pid"]
        os.close(w)
        done = json.loads(ours.recv(4096))
        assert done == {"exit": pid, "code": 0}, (tmp_path / "c.stderr").read_text()
    finally:
        ours.close()
        server.wait(30)


def test_only_the_main_thread_gets_a_warm_parent() -> None:
    """A parent-death signal follows the thread that forked: a parent started by a thread
    that ends would end the runs it serves."""
    import threading

    from nvsc.runtime import forkserver

    got: list[object] = []
    t = threading.Thread(target=lambda: got.append(forkserver.warm_parent(dict(os.environ))))
    t.start()
    t.join()
    assert got == [None]


def test_a_child_works_in_the_directory_of_the_process_that_asked_for_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Not the server's (a warm parent started elsewhere would lend its children its own,
    and a run's relative paths would land there)."""
    fs = _server(tmp_path)
    try:
        (tmp_path / "here").mkdir()
        monkeypatch.chdir(tmp_path / "here")
        p = fs.spawn(["nvsc", "cwd"], dict(os.environ), tmp_path / "c.stderr")
        assert p.wait(30) == 0
        assert (tmp_path / "c.stderr").read_text() == str(tmp_path / "here")
    finally:
        fs.close()
