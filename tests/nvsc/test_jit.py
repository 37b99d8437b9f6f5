"""nvsc.jit: numba's cache is keyed by every jitted source, so a changed callee recompiles."""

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


@njit(cache=True)
def g(x):
    return x + {add}
"""


def _tree(tmp_path: Path, add: int) -> Path:
    for pkg in ("nvsc", "plants", "controllers", "transport"):
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").write_text("")
    shutil.copy(jit.__file__, tmp_path / "nvsc" / "jit.py")
    (tmp_path / "controllers" / "a.py").write_text(A)
    (tmp_path / "plants" / "b.py").write_text(B.format(add=add))
    return tmp_path


def _run(tree: Path) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    env["PYTHONPATH"] = str(tree)
    code = "from controllers.a import f; from nvsc import jit; print(f(1), jit.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, check=True,
                         capture_output=True, text=True)  # fmt: skip
    return out.stdout.strip()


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


def test_the_digest_covers_jitted_sources_only(tmp_path):
    tree = _tree(tmp_path, add=1)
    d0 = jit.sources_digest(tree)
    (tree / "plants" / "plain.py").write_text("X = 1\n")  # no jitted code: same key
    assert jit.sources_digest(tree) == d0
    (tree / "plants" / "b.py").write_text(B.format(add=1) + "\n# a comment\n")
    assert jit.sources_digest(tree) != d0


def test_old_caches_are_pruned_to_the_most_recent(tmp_path):
    base = tmp_path / "numba"
    for k in range(jit.KEEP + 3):
        d = base / f"old{k}"
        d.mkdir(parents=True)
        os.utime(d, (1000 + k, 1000 + k))
    current = base / "now"
    current.mkdir()
    jit._prune(base, current)
    left = sorted(p.name for p in base.iterdir())
    assert "now" in left and len(left) == jit.KEEP
    assert left == sorted(["now", *(f"old{k}" for k in range(4, jit.KEEP + 3))])


def test_this_process_caches_under_the_digest_of_its_sources():
    if jit.CACHE_DIR is None:
        pytest.skip("no writable cache directory here")
    assert jit.CACHE_DIR.name == jit.sources_digest()
    assert numba.config.CACHE_DIR == str(jit.CACHE_DIR)


def test_every_jitted_module_takes_njit_from_nvsc_jit():
    offenders = []
    for pkg in jit.PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if path == Path(jit.__file__).resolve():
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module == "numba":
                    offenders += [f"{path.relative_to(ROOT)}: from numba import {a.name}"
                                  for a in node.names if a.name in ("njit", "jit")]  # fmt: skip
                elif (isinstance(node, ast.Attribute) and node.attr in ("njit", "jit")
                      and isinstance(node.value, ast.Name) and node.value.id == "numba"):  # fmt: skip
                    offenders.append(f"{path.relative_to(ROOT)}: numba.{node.attr}")
    assert offenders == []
