"""A rich progress bar on stderr when it is a terminal; nothing when piped or redirected.

Library functions take a ``progress(done, total)`` callback (``total`` None when unknown) and
know nothing of terminals; the CLI and the scripts pass the one made here.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

Progress = Callable[[int, int | None], None]
#: Redraws at most this often (s): a callback per message must stay cheap.
_EVERY_S = 0.1


@contextmanager
def progress_bar(description: str, unit: str, force: bool | None = None) -> Iterator[Progress]:
    """A ``progress(done, total)`` callback drawing a bar of ``description`` (``unit`` done).

    ``force`` overrides the terminal test (tests); quiet otherwise when stderr is no TTY.
    """
    if not (sys.stderr.isatty() if force is None else force):
        yield _quiet
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.progress import Progress as Bar

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn(unit), TimeElapsedColumn(), TimeRemainingColumn())  # fmt: skip
    with Bar(*columns, console=Console(stderr=True, force_terminal=force), transient=True) as bar:
        task = bar.add_task(description, total=None)
        last = [0.0]

        def update(done: int, total: int | None) -> None:
            now = time.monotonic()
            if now - last[0] >= _EVERY_S or (total is not None and done >= total):
                last[0] = now
                bar.update(task, completed=done, total=total)

        yield update


def _quiet(done: int, total: int | None) -> None:
    """No bar (stderr is not a terminal)."""


class Steps:
    """A campaign's runs counted on a bar on a terminal, or one line each on stderr when
    piped (a log of what ran)."""

    def __init__(self, bar: Progress, total: int | None, tty: bool | None = None) -> None:
        self._bar = bar
        self.total = total
        self.done = 0
        self._tty = sys.stderr.isatty() if tty is None else tty
        bar(0, total)

    def step(self, line: str) -> None:
        """One run finished; ``line`` says what it found."""
        self.done += 1
        self._bar(self.done, self.total)
        if not self._tty:
            print(line, file=sys.stderr, flush=True)
