"""A git worktree of another commit, for the benchmarks that compare two trees turn about."""

from __future__ import annotations

import contextlib
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


@contextlib.contextmanager
def worktree_of(rev: str) -> Iterator[Path]:
    """A detached worktree of ``rev`` (any git rev) in a temporary directory, removed after
    (its compiled-code cache with it)."""
    with tempfile.TemporaryDirectory(prefix="nvsc-ab-") as tmp:
        tree = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(HERE), "worktree", "add", "-q", "--detach", str(tree),
                        rev], check=True)  # fmt: skip
        try:
            yield tree
        finally:
            subprocess.run(["git", "-C", str(HERE), "worktree", "remove", "--force", str(tree)],
                           check=False)  # fmt: skip
