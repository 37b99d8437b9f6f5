"""Imports go down only: the layers' import contract, read from every module's source."""

from __future__ import annotations

from pathlib import Path

import pytest

import nvsc
from nvsc import jit

ROOT = Path(nvsc.__file__).resolve().parent.parent

#: The base every layer may import: errors, the registry, seeding, bounded file reads and
#: the compiled-code cache with the exact math it compiles in. They import nothing of nvsc but
#: each other.
BASE = {"nvsc.errors", "nvsc.registry", "nvsc.seeding", "nvsc.files", "nvsc.jit", "nvsc.libm"}
#: The layers below the top package: the control laws, the models, the transports, the
#: scenario files.
LOWER = ("controllers", "plants", "transport", "scenarios")
TOP = ("nvsc", "nvsc_cli", *LOWER)


def _imports(path: Path, root: Path = ROOT) -> list[str]:
    """The modules of nvsc's tree that ``path`` imports, wherever the import stands:
    relative imports resolved, ``from a import b`` as ``a.b`` where ``b`` is a module."""
    names = jit._imported(path, path.read_text(), root)
    return sorted(n for n in names if n.split(".")[0] in TOP and _is_module(n, root))


def _is_module(name: str, root: Path) -> bool:
    p = root.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _upward(path: Path, root: Path = ROOT) -> list[str]:
    """The imports of ``path`` (a module of a lower layer) that reach above nvsc's base."""
    return [n for n in _imports(path, root)
            if (_under(n, "nvsc") and n not in BASE and n != "nvsc") or _under(n, "nvsc_cli")]  # fmt: skip


def _modules(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


def _under(name: str, pkg: str) -> bool:
    return name == pkg or name.startswith(pkg + ".")


@pytest.mark.parametrize("pkg", LOWER)
def test_lower_layers_import_only_the_base_of_nvsc(pkg):
    bad = [f"{p.relative_to(ROOT)}: {n}" for p in _modules(pkg) for n in _upward(p)]
    assert bad == []


def test_the_base_imports_nothing_of_nvsc_above_it():
    bad = []
    for mod in BASE:
        path = ROOT / (mod.replace(".", "/") + ".py")
        bad += [f"{mod}: {n}" for n in _upward(path)]
    assert bad == []


def test_no_library_module_imports_the_cli():
    bad = [f"{p.relative_to(ROOT)}: {n}"
           for pkg in ("nvsc", *LOWER) for p in _modules(pkg)
           for n in _imports(p) if _under(n, "nvsc_cli")]  # fmt: skip
    assert bad == []


def test_the_checker_sees_upward_imports_in_every_spelling(tmp_path):
    # The contract must be able to fail: absolute, relative, inside a function, from the
    # package; the base itself and a name that is not a module pass.
    for f in ("nvsc/__init__.py", "nvsc/sim.py", "nvsc/errors.py", "plants/__init__.py",
              "plants/m.py", "nvsc_cli/__init__.py"):  # fmt: skip
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("")
    m = tmp_path / "plants" / "m.py"
    for code, want in [
        ("def f():\n    from nvsc.sim import simulate\n", ["nvsc.sim"]),
        ("from nvsc import sim\n", ["nvsc.sim"]),
        ("import nvsc.sim as s\n", ["nvsc.sim"]),
        ("import nvsc_cli\n", ["nvsc_cli"]),
        ("from nvsc import errors, __version__\nfrom nvsc.errors import NvscError\n", []),
    ]:
        m.write_text(code)
        assert _upward(m, tmp_path) == want, code
    e = tmp_path / "nvsc" / "errors.py"
    e.write_text("from .sim import simulate\nfrom . import sim\n")
    assert _upward(e, tmp_path) == ["nvsc.sim"]
