"""Signal handlers that never take a lock.

A Python signal handler runs in the main thread between two bytecodes, so it can run inside
a ``threading.Event.set`` of the very event it sets, or inside any other code holding a lock
it needs: it then waits for a lock its own thread holds, for ever. That hung the node hosts:
the supervisor sends SIGTERM to a host once per node it hosts, and fifteen of them in a row
caught the host inside the first one's ``stop.set()`` (the supervisor killed it after its
grace and reported fifteen dead nodes instead of the runaway that had ended the run).

:class:`SignalRelay`'s handler only writes the signal's number to a pipe, a system call
that takes no lock; a watcher thread reads it and performs the action.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Callable, Iterable
from typing import Any

#: What a stop is asked with.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class SignalRelay:
    """Call ``action(signum)`` on a watcher thread for each of ``signals`` received.

    Must be created on the main thread (Python installs handlers only there). Signals that
    arrive faster than the watcher runs may be folded into one call (as the kernel folds
    a pending signal); the action must be idempotent, as setting an event is. In a child
    forked from this process a relayed signal goes to the handler from before the relay
    (the child has no watcher thread).

    Parameters
    ----------
    action
        Called with the signal's number, on the watcher thread.
    signals
        The signals relayed (default: SIGTERM and SIGINT).
    """

    def __init__(self, action: Callable[[int], Any], signals: Iterable[int] = STOP_SIGNALS) -> None:
        if threading.current_thread() is not threading.main_thread():
            raise ValueError("a signal relay is made on the main thread")
        self._action = action
        self._pid = os.getpid()
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)
        self._old = {s: signal.signal(s, self._on_signal) for s in signals}
        self._thread = threading.Thread(target=self._watch, name="signals", daemon=True)
        self._thread.start()

    def _on_signal(self, signum: int, frame: Any) -> None:
        if os.getpid() != self._pid:
            # A forked child: it has no watcher, and the pipe leads to the parent's. It gets
            # what it had before the relay, and this signal goes there.
            old = self._old.get(signum, signal.SIG_DFL)
            try:
                signal.signal(signum, old)
            except ValueError:  # forked off the main thread: nothing can be put back
                return
            if callable(old):
                old(signum, frame)
            elif old == signal.SIG_DFL:
                os.kill(os.getpid(), signum)
            return
        # A full pipe drops the byte: a call for this signal is on its way already.
        with contextlib.suppress(OSError):
            os.write(self._w, bytes([signum]))

    def _watch(self) -> None:
        while True:
            try:
                data = os.read(self._r, 64)
            except OSError:
                return
            if not data or _STOP in data:  # closed, or restore()'s sentinel
                return
            for signum in dict.fromkeys(data):  # each signal once per read, in order
                try:
                    self._action(signum)
                except Exception:  # the next signal must still get through
                    continue

    def restore(self) -> None:
        """Put the previous handlers back and end the watcher (main thread only; again: no
        effect)."""
        if not self._old:
            return
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}
        with contextlib.suppress(OSError):
            os.write(self._w, bytes([_STOP]))  # ends the watcher whoever else holds the pipe
        self._thread.join(5.0)
        with contextlib.suppress(OSError):
            os.close(self._w)
        if not self._thread.is_alive():  # else its descriptor stays its own
            with contextlib.suppress(OSError):
                os.close(self._r)


#: A byte no signal number is: restore()'s word to the watcher.
_STOP = 0


def stop_on_signals(stop: threading.Event, signals: Iterable[int] = STOP_SIGNALS) -> SignalRelay:
    """Set ``stop`` when one of ``signals`` comes (SIGTERM, SIGINT by default)."""
    return SignalRelay(lambda _signum: stop.set(), signals)


__all__ = ["STOP_SIGNALS", "SignalRelay", "stop_on_signals"]
