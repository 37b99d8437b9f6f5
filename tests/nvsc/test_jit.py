"""nvsc.jit: numba's cache is keyed by every source jitted code may use, so a changed callee
recompiles; only nvsc's own cache directories are pruned; a process whose sources changed
under it stops caching."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import pytest

from nvsc import jit

ROOT = Path(jit.__file__).resolve().parent.parent

A = """
from nvsc.jit import njit
from plants.b import g


@njit(cache=True)
def f(x):
    return g(x) * 2
"""
B = """
from nvsc.jit import njit
from plants.c import K


@njit(cache=True)
def g(x):
    return x + {add} + K
"""
C = "K = {k}\n"  # no jitted code: a constant the compiled g freezes in


def _tree(tmp_path: Path, add: int, k: int = 0) -> Path:
    for pkg in ("nvsc", "plants", "controllers", "transport"):
        (tmp_path / pkg).mkdir(parents=True, exist_ok=True)
        (tmp_path / pkg / "__init__.py").write_text("")
    shutil.copy(jit.__file__, tmp_path / "nvsc" / "jit.py")
    (tmp_path / "controllers" / "a.py").write_text(A)
    (tmp_path / "plants" / "b.py").write_text(B.format(add=add))
    (tmp_path / "plants" / "c.py").write_text(C.format(k=k))
    return tmp_path


def _env(tree: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("NUMBA_") and k not in ("PYTHONPATH", "XDG_CACHE_HOME")}  # fmt: skip
    return env | {"PYTHONPATH": str(tree)} | extra


def _run(tree: Path, code: str | None = None, **extra: str) -> str:
    code = code or "from controllers.a import f; from nvsc import jit; print(f(1), jit.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=_env(tree, **extra),
                         check=True, capture_output=True, text=True)  # fmt: skip
    return out.stdout.strip() + out.stderr.strip()


def test_a_changed_callee_in_another_file_is_recompiled_not_loaded_stale(tmp_path):
    # numba's own cache checks only the caller's file: f's cached code would still add 1.
    tree = _tree(tmp_path, add=1)
    first, cache = _run(tree).split()
    assert first == "4"
    assert Path(cache).parent == tree / "nvsc" / "__pycache__" / "numba"
    assert any(Path(cache).rglob("*.nbi"))  # it did cache
    again, cache_again = _run(tree).split()
    assert (again, cache_again) == ("4", cache)  # unchanged sources: the same cache
    (tree / "plants" / "b.py").write_text(B.format(add=2))
    changed, cache_changed = _run(tree).split()
    assert changed == "6"
    assert cache_changed != cache
    # A module without jitted code that a jitted one imports counts too (its globals are
    # frozen into the compiled code).
    (tree / "plants" / "c.py").write_text(C.format(k=10))
    assert _run(tree).split()[0] == "26"


def test_the_digest_covers_what_jitted_code_imports_and_nothing_else(tmp_path):
    tree = _tree(tmp_path, add=1)
    d0 = jit.sources_digest(tree)
    (tree / "plants" / "plain.py").write_text("X = 1\n")  # imported by no jitted module
    (tree / "plants" / ".#b.py").symlink_to(tree / "plants" / "gone.py")  # an editor's lock
    assert jit.sources_digest(tree) == d0
    (tree / "plants" / "c.py").write_text(C.format(k=0) + "# a comment\n")
    assert jit.sources_digest(tree) != d0


def test_a_source_changed_while_the_process_ran_stops_its_caching(tmp_path):
    tree = _tree(tmp_path, add=1)
    code = ("import pathlib; from nvsc import jit; "
            "p = pathlib.Path('plants/b.py'); p.write_text(p.read_text().replace('+ 1', '+ 2')); "
            "from controllers.a import f; print(f(1), sorted(jit.CACHE_DIR.rglob('*.nbi')))")  # fmt: skip
    out = _run(tree, code)
    assert out.startswith("6 []")  # the new code runs, and none of it is stored
    assert "not cached in this process" in out and "b.py changed" in out
    (tree / "plants" / "b.py").write_text(B.format(add=1))  # back as it was hashed
    assert _run(tree).split()[0] == "4"


def test_a_changed_numba_variable_does_not_move_the_cache(tmp_path):
    # numba reloads its config (CACHE_DIR too) whenever a NUMBA_* variable changed
    tree = _tree(tmp_path, add=1)
    code = ("import os; from nvsc import jit; from nvsc.jit import njit; "
            "h = njit(cache=True)(lambda x: x); os.environ['NUMBA_OPT'] = '2'; "
            "from controllers.a import f; f(1); "
            "print(sorted(str(p.relative_to(jit.CACHE_DIR)).split('/')[0] "
            "for p in jit.CACHE_DIR.rglob('*.nbi')))")  # fmt: skip
    out = _run(tree, code)
    assert "controllers" in out and "plants" in out, out


def test_numba_cache_dir_gets_a_directory_of_its_own(tmp_path):
    tree = _tree(tmp_path / "tree", add=1)
    shared = tmp_path / "shared"
    theirs = [shared / n for n in ("otherproj_aaaa", "photos", "0123456789abcdef")]
    for d in theirs:
        d.mkdir(parents=True)
        os.utime(d, (1000, 1000))
    first, cache = _run(tree, NUMBA_CACHE_DIR=str(shared)).split()
    assert first == "4" and Path(cache).parent == shared / "nvsc"
    assert all(d.is_dir() for d in theirs)  # nothing of anybody else's is touched


def test_only_this_modules_old_caches_are_pruned_to_the_most_recent(tmp_path):
    base = tmp_path / "numba"
    ours = []
    for k in range(jit.KEEP + 3):
        d = base / f"{k:016x}"
        d.mkdir(parents=True)
        (d / jit.MARK).touch()
        os.utime(d / jit.MARK, (1000 + k, 1000 + k))
        ours.append(d.name)
    foreign = [base / "not-ours", base / "fedcba9876543210"]  # the second has no marker
    for d in foreign:
        d.mkdir()
    current = base / "ffffffffffffffff"
    current.mkdir()
    (current / jit.MARK).touch()
    jit._prune(base, current)
    left = sorted(p.name for p in base.iterdir())
    assert left == sorted([current.name, *ours[-(jit.KEEP - 1) :], *(d.name for d in foreign)])


def test_this_process_caches_under_the_digest_of_its_sources():
    if jit.CACHE_DIR is None:
        pytest.skip("no writable cache directory here")
    assert jit.CACHE_DIR.name == jit.sources_digest()
    from nvsc.sim import _run_kernel

    assert _run_kernel._cache.cache_path.startswith(str(jit.CACHE_DIR))
    assert numba.config.CACHE_DIR in ("", str(jit.CACHE_DIR))


def test_no_module_of_nvsc_uses_numba_but_through_nvsc_jit():
    # Any other decorator (numba.jit, vectorize, register_jitable, ...) would escape the
    # cache's key; nvsc.jit is the one door.
    offenders = []
    for pkg in jit.PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if path == Path(jit.__file__).resolve():
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])  # fmt: skip
                offenders += [f"{path.relative_to(ROOT)}:{node.lineno}: {n}"
                              for n in names if n == "numba" or n.startswith("numba.")]  # fmt: skip
    assert offenders == []
