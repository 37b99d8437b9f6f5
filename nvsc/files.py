"""Reading the files a user names: regular files only, never more than a limit.

A FIFO would block the reader until someone writes to it, ``/dev/zero`` would fill memory,
a directory or a socket cannot be read: each is refused by what :func:`os.stat` says,
before the file is opened. :func:`atomic_output` writes a file so that it exists whole or not at all. Every layer may
import this module (of nvsc it imports only the errors).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from nvsc.errors import LogError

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


def output_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be an output file (``None``: it can): it exists and is not a
    regular file (writing would replace a FIFO, a device or a directory by a file)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        return f"cannot write: {exc.strerror or exc}"
    if not stat.S_ISREG(st.st_mode):
        return f"{_kind(st.st_mode)}, not a regular file: an output replaces only a file"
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


@contextmanager
def atomic_output(path: Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """A file that appears under ``path`` only once it is completely written.

    Data go to a hidden temporary file beside ``path``, renamed over it at the end; on any
    error (a full disk included) the temporary file is removed and ``path`` is untouched. An
    :class:`OSError` becomes a :class:`~nvsc.errors.LogError` naming ``path``.
    """
    if (why := output_problem(path)) is not None:
        raise LogError(f"{path}: {why}")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fh = open(tmp, mode)
    except OSError as exc:
        raise LogError(f"{path}: cannot write: {exc.strerror or exc}") from exc
    try:
        with fh:
            yield fh
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise LogError(f"{path}: cannot write: {exc.strerror or exc}") from exc
        raise
