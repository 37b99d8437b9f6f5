"""numba for nvsc: the compiled-code cache keyed by every source the compiled code comes from.

numba's on-disk cache (``@njit(cache=True)``) checks only the source file of the function
it loads. The whole-run kernel in ``nvsc/sim.py`` compiles in the plant's RK4 step from
``plants/vehicle.py``, the controller tick from ``controllers/nvsc.py`` and more; after one
of those files changes (an edit, a ``git pull`` into an editable install) while
``nvsc/sim.py`` does not, numba loads the old kernel and the run silently executes the old
code. Every module with jitted code therefore takes :func:`njit` from here (a test refuses
any other use of numba in nvsc's packages), and each cached function is cached in a
directory named by a hash of the **sources it may depend on**: every module that imports
this one and every module of nvsc's packages those import, transitively (their globals are
frozen into the compiled code too). A change to any of them starts a fresh cache (one
compile, about 20 s).

A process snapshots those sources when it first imports this module. If a jitted module it
imports later differs from its snapshot (the sources were edited while it ran), nothing of
that process is cached any more (its code would be stored under the old hash): it warns
once and compiles in memory.

The directory is ``nvsc/__pycache__/numba/<hash>`` beside the sources where that is
writable (each checkout keeps its own, as numba's default did), else
``$XDG_CACHE_HOME/nvsc/numba/<hash>`` (``~/.cache``); with ``NUMBA_CACHE_DIR`` set,
``$NUMBA_CACHE_DIR/nvsc/<hash>``. Where none is writable, nothing is cached (with a warning).
Only directories this module made (a marker file inside) are pruned, to the :data:`KEEP`
most recently used.
"""

from __future__ import annotations

import ast
import contextlib
import hashlib
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
from llvmlite import ir
from numba.core import types
from numba.core.caching import NullCache
from numba.extending import intrinsic

__all__ = ["CACHE_DIR", "KEEP", "as_float64", "as_int64", "fdiv", "fma", "njit", "sources_digest"]

ROOT = Path(__file__).resolve().parent.parent
#: The packages whose modules jitted code may use.
PACKAGES = ("controllers", "plants", "nvsc", "transport")
#: How many source versions' caches a cache directory keeps (the most recently used).
KEEP = 4
#: The file that marks a cache directory as this module's (only those are pruned).
MARK = ".nvsc-numba-cache"
_HASHED = re.compile(r"[0-9a-f]{16}")


def _module_file(name: str, root: Path) -> Path | None:
    """The source of module ``name`` if it is one of :data:`PACKAGES` under ``root``."""
    parts = name.split(".")
    if parts[0] not in PACKAGES:
        return None
    for path in (root.joinpath(*parts).with_suffix(".py"), root.joinpath(*parts, "__init__.py")):
        if path.is_file():
            return path
    return None


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(path: Path, text: str, root: Path) -> set[str]:
    """The absolute names of the modules ``path`` imports (``from a import b``: ``a`` and
    ``a.b``, which may be a module), relative imports resolved."""
    name = _module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(text, str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join([*base, *([node.module] if node.module else [])])
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _sources(root: Path) -> list[Path]:
    """Every module that imports ``nvsc.jit`` and every module of :data:`PACKAGES` those
    import, transitively (regular files only; editors' hidden files are not modules)."""
    todo: list[Path] = []
    for pkg in PACKAGES:
        for path in (root / pkg).rglob("*.py"):
            if path.name.startswith(".") or not path.is_file():
                continue
            with contextlib.suppress(OSError, UnicodeDecodeError):
                if "nvsc.jit" in path.read_text() or path == root / "nvsc" / "jit.py":
                    todo.append(path)
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        try:
            names = _imported(path, path.read_text(), root)
        except (OSError, SyntaxError, UnicodeDecodeError, ValueError):
            continue  # hashed as it is; an unreadable module fails on import anyway
        todo += [f for n in names if (f := _module_file(n, root)) is not None and f not in seen]
    return sorted(seen)


def _file_hashes(root: Path) -> dict[Path, str]:
    out = {}
    for path in _sources(root):
        with contextlib.suppress(OSError):
            out[path] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def sources_digest(root: Path = ROOT) -> str:
    """A hash (16 hex digits) of the paths and contents of the sources jitted code under
    ``root`` may depend on (see the module's description)."""
    h = hashlib.sha256()
    for path, digest in sorted(_file_hashes(root).items()):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + digest.encode() + b"\0")
    return h.hexdigest()[:16]


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=d).close()
        (d / MARK).touch()  # marks it as ours, and as used now
    except OSError:
        return False
    return True


def _prune(base: Path, current: Path) -> None:
    """Remove all but the :data:`KEEP` most recently used of this module's caches in
    ``base`` (directories named by a hash, with the marker file inside)."""
    with contextlib.suppress(OSError):
        ours = [d for d in base.iterdir()
                if _HASHED.fullmatch(d.name) and (d / MARK).is_file()]  # fmt: skip
        ours.sort(key=lambda d: (d / MARK).stat().st_mtime)
        for old in ours[:-KEEP]:
            if old != current:
                shutil.rmtree(old, ignore_errors=True)


def _choose(digest: str) -> Path | None:
    env = os.environ.get("NUMBA_CACHE_DIR")
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    bases = [Path(env) / "nvsc"] if env else [ROOT / "nvsc" / "__pycache__" / "numba",
                                              Path(xdg) / "nvsc" / "numba"]  # fmt: skip
    for base in bases:
        if _writable(base / digest):
            _prune(base, base / digest)
            return base / digest
    return None


_SNAPSHOT = _file_hashes(ROOT)
#: Where numba caches nvsc's compiled code in this process (``None``: nothing is cached).
CACHE_DIR = _choose(sources_digest())
_cached: list[Any] = []  # the dispatchers made with a cache, to turn it off if tainted
_state = {"tainted": CACHE_DIR is None, "warned": False}


def _warn(why: str) -> None:
    if not _state["warned"]:
        _state["warned"] = True
        warnings.warn(f"nvsc: compiled code is not cached in this process: {why}", stacklevel=3)


def _taint(path: Path) -> None:
    """Stop caching: ``path`` changed since this process hashed the sources."""
    _state["tainted"] = True
    for disp in _cached:
        disp._cache = NullCache()  # numba's own off switch (what cache=False installs)
    _warn(f"{path} changed while this process ran")


def njit(fn: Callable[..., Any] | None = None, **options: Any) -> Any:
    """``numba.njit`` with its cache (``cache=True``) in :data:`CACHE_DIR`."""
    if fn is None:
        return lambda f: njit(f, **options)
    if options.get("cache"):
        path = Path(fn.__code__.co_filename).resolve()
        if not any(path.is_relative_to(ROOT / pkg) for pkg in PACKAGES):
            # not nvsc's: its dependencies are not hashed, so it is not cached
            return numba.njit(**{**options, "cache": False})(fn)
        now = None
        with contextlib.suppress(OSError):
            now = hashlib.sha256(path.read_bytes()).hexdigest()
        if path not in _SNAPSHOT or now != _SNAPSHOT[path]:
            _taint(path)
        if _state["tainted"]:
            if CACHE_DIR is None:
                _warn("no writable cache directory")
            options = {**options, "cache": False}
        else:
            # numba places a function's cache when it is decorated, from its config, which
            # it reloads from the environment whenever a NUMBA_* variable changed.
            numba.config.CACHE_DIR = str(CACHE_DIR)
    disp = numba.njit(**options)(fn)
    if options.get("cache"):
        _cached.append(disp)
    return disp


# Operations numba's Python semantics do not give, for jitted code that must be exact to the
# bit and stay vectorisable (nvsc.libm). They compile to one LLVM instruction each.


@intrinsic
def fma(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    """``a * b + c`` rounded once (IEEE 754 fusedMultiplyAdd), as jitted code's ``fma(a, b, c)``."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        f64 = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [f64], ir.FunctionType(f64, [f64] * 3))
        return builder.call(fn, args)

    return sig, codegen


@intrinsic
def fdiv(typingctx: Any, a: Any, b: Any) -> Any:
    """``a / b`` by IEEE 754 (``b == 0`` gives an infinity or NaN, no ZeroDivisionError).

    numba's ``/`` tests the divisor and may raise; that branch keeps LLVM from vectorising
    the loop around it.
    """
    sig = types.float64(types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fdiv(args[0], args[1])

    return sig, codegen


@intrinsic
def as_int64(typingctx: Any, x: Any) -> Any:
    """The bits of float64 ``x`` as an int64 (a reinterpretation, not a conversion)."""
    sig = types.int64(types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.bitcast(args[0], ir.IntType(64))

    return sig, codegen


@intrinsic
def as_float64(typingctx: Any, bits: Any) -> Any:
    """The float64 whose bits are int64 ``bits`` (the inverse of :func:`as_int64`)."""
    sig = types.float64(types.int64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen
