"""numba's compiled-code cache, keyed by every source that compiled code comes from.

numba's on-disk cache (``@njit(cache=True)``) checks only the source file of the function
it loads. The whole-run kernel in ``nvsc/sim.py`` compiles in the plant's RK4 step from
``plants/vehicle.py``, the controller tick from ``controllers/nvsc.py`` and more; after one
of those files changes (an edit, a ``git pull`` into an editable install) while
``nvsc/sim.py`` does not, numba loads the old kernel and the run silently executes the old
code. Every module with jitted code therefore takes :func:`njit` from here: before the first
decoration this module points numba's cache at a directory named by a hash of every source
file of nvsc's packages that holds jitted code, so a change to any of them starts a fresh
cache (one compile, about 20 s), and the code that runs is always the code on disk.

The directory is ``nvsc/__pycache__/numba/<hash>`` beside the sources where that is
writable (each checkout keeps its own, as numba's default did), else
``$XDG_CACHE_HOME/nvsc/numba/<hash>`` (``~/.cache``); ``NUMBA_CACHE_DIR``, if set, takes
the place of ``.../numba``. The most recently used :data:`KEEP` hashes are kept.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import numba
from numba import njit

__all__ = ["CACHE_DIR", "KEEP", "njit", "sources_digest"]

ROOT = Path(__file__).resolve().parent.parent
#: The packages whose jitted functions may call each other.
PACKAGES = ("controllers", "plants", "nvsc", "transport")
#: How many source versions' caches a cache directory keeps (the most recently used).
KEEP = 4


def sources_digest(root: Path = ROOT) -> str:
    """A hash (16 hex digits) of the paths and contents of every ``.py`` file of
    :data:`PACKAGES` under ``root`` that holds jitted code (mentions ``njit``)."""
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            text = path.read_bytes()
            if b"njit" in text:
                h.update(path.relative_to(root).as_posix().encode() + b"\0" + text + b"\0")
    return h.hexdigest()[:16]


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=d).close()
    except OSError:
        return False
    return True


def _prune(base: Path, current: Path) -> None:
    """Remove all but the :data:`KEEP` most recently used caches in ``base``."""
    with contextlib.suppress(OSError):
        os.utime(current)
        dirs = sorted((d for d in base.iterdir() if d.is_dir()), key=lambda d: d.stat().st_mtime)
        for old in dirs[:-KEEP]:
            if old != current:
                shutil.rmtree(old, ignore_errors=True)


def _choose() -> Path | None:
    env = os.environ.get("NUMBA_CACHE_DIR")
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    bases = [Path(env)] if env else [ROOT / "nvsc" / "__pycache__" / "numba",
                                     Path(xdg) / "nvsc" / "numba"]  # fmt: skip
    digest = sources_digest()
    for base in bases:
        if _writable(base / digest):
            _prune(base, base / digest)
            return base / digest
    return None  # nowhere writable: numba's own choice (it warns if it cannot cache)


#: Where numba caches nvsc's compiled code in this process (``None``: numba's default).
CACHE_DIR = _choose()
if CACHE_DIR is not None:
    numba.config.CACHE_DIR = str(CACHE_DIR)
