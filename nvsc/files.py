"""Reading the files a user names: regular files only, never more than a limit.

A FIFO would block the reader until someone writes to it, ``/dev/zero`` would fill memory,
a directory or a socket cannot be read: each is refused by what :func:`os.stat` says,
before the file is opened. Every layer may import this module (it imports nothing of nvsc).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

#: Largest scenario file (a 1000-follower explicit adjacency is about 6 MB of TOML).
SCENARIO_LIMIT = 64 * 2**20
#: Largest DBC file (the largest published DBCs are a few MB).
DBC_LIMIT = 64 * 2**20
#: Largest key file or zenoh configuration.
SMALL_LIMIT = 2**20


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):  # fmt: skip
        if test(mode):
            return name
    return "not a regular file"


def input_problem(path: str | Path, limit: int) -> str | None:
    """Why ``path`` cannot be read as an input file (``None``: it can): missing, unreadable,
    not a regular file, or larger than ``limit`` bytes."""
    try:
        st = os.stat(path)
    except OSError as exc:
        return f"cannot read: {exc.strerror or exc}"
    if not stat.S_ISREG(st.st_mode):
        return f"{_kind(st.st_mode)}, not a regular file"
    if st.st_size > limit:
        return f"{st.st_size:,} bytes: larger than the {limit:,} bytes an input may have"
    return None


def read_input(path: str | Path, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes.

    Raises
    ------
    ValueError
        With what is wrong (:func:`input_problem`), for the caller to name the file.
    """
    why = input_problem(path, limit)
    if why is not None:
        raise ValueError(why)
    try:
        with open(path, "rb") as fh:
            parts, size = [], 0
            while part := fh.read(1 << 20):
                parts.append(part)
                size += len(part)
                if size > limit:  # it grew after the stat
                    raise ValueError(f"larger than the {limit:,} bytes an input may have")
    except OSError as exc:
        raise ValueError(f"cannot read: {exc.strerror or exc}") from exc
    return b"".join(parts)
