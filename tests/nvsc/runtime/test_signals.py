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
