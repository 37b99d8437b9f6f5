"""Stop signals reach a node through a relay whose handler takes no lock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from nvsc.runtime.signals import SignalRelay, stop_on_signals

ROOT = Path(__file__).resolve().parents[3]

#: A node's main thread sets its stop event again and again (a host's bodies end and the
#: host's callbacks set it) while its supervisor sends SIGTERM once per hosted node. A
#: handler that sets the event itself runs inside one of those ``set`` calls and waits for
#: the lock its own thread holds (a plain handler hung in 2 of 5 such runs).
CHILD = """
import sys, threading
from nvsc.runtime.signals import stop_on_signals
stop = threading.Event()
stop_on_signals(stop)
print("ready", flush=True)
for _ in range(2_000_000):
    stop.set()
print("done", flush=True)
"""


def test_a_burst_of_sigterms_while_the_main_thread_sets_the_event_never_hangs():
    for _ in range(3):
        p = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True,
                             cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
        try:
            assert p.stdout is not None and p.stdout.readline().strip() == "ready"
            for _ in range(2000):
                try:
                    os.kill(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    break
            try:
                out, _ = p.communicate(timeout=60)  # a hang guard: the loop takes a second
            except subprocess.TimeoutExpired:
                raise AssertionError("the process hung in its signal handler") from None
            assert p.returncode == 0 and out.strip() == "done"
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()


def test_the_relay_calls_its_action_off_the_main_thread_and_restores_the_old_handler():
    got: list[tuple[int, str]] = []
    came = threading.Event()

    def action(signum: int) -> None:
        got.append((signum, threading.current_thread().name))
        came.set()

    before = signal.getsignal(signal.SIGUSR1)
    relay = SignalRelay(action, (signal.SIGUSR1,))
    try:
        os.kill(os.getpid(), signal.SIGUSR1)
        assert came.wait(30)  # a hang guard
        assert got == [(signal.SIGUSR1, "signals")]
    finally:
        relay.restore()
    assert signal.getsignal(signal.SIGUSR1) is before


def test_stop_on_signals_sets_the_event():
    stop = threading.Event()
    relay = stop_on_signals(stop, (signal.SIGUSR2,))
    try:
        os.kill(os.getpid(), signal.SIGUSR2)
        assert stop.wait(30)  # a hang guard
    finally:
        relay.restore()


def test_a_forked_child_gets_the_old_handlers_and_restore_ends_the_watcher_at_once():
    """A child forked after the relay has no watcher: its SIGTERM must not reach the
    parent's (through the inherited pipe), and the parent's restore() must not wait for
    the child to close that pipe."""
    stop = threading.Event()
    relay = stop_on_signals(stop)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: says it runs, then SIGTERM's default action ends it
        os.write(w, b"r")
        signal.pause()
        os._exit(0)
    try:
        assert os.read(r, 1) == b"r"
        os.kill(pid, signal.SIGTERM)
        for _ in range(600):  # a hang guard (a child that ignored it)
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            threading.Event().wait(0.05)
        else:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            raise AssertionError("the child did not end on SIGTERM")
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM
        assert not stop.is_set()
    finally:
        os.close(r)
        os.close(w)
        relay.restore()
        relay.restore()  # twice: no effect
    assert not relay._thread.is_alive()


def test_an_action_that_raises_does_not_end_the_relay():
    calls: list[int] = []
    came = threading.Event()

    def action(signum: int) -> None:
        calls.append(signum)
        if len(calls) == 2:
            came.set()
        raise RuntimeError("a bad action")

    relay = SignalRelay(action, (signal.SIGUSR1,))
    try:
        os.kill(os.getpid(), signal.SIGUSR1)
        while not calls:  # the first call, before the second signal (else they fold)
            threading.Event().wait(0.01)
        os.kill(os.getpid(), signal.SIGUSR1)
        assert came.wait(30)  # a hang guard
    finally:
        relay.restore()
