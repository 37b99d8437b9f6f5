"""Imports go down only: the layers' import contract, read from every module's source."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import nvsc

ROOT = Path(nvsc.__file__).resolve().parent.parent

#: The base every layer may import: errors, the registry, seeding, bounded file reads and
#: the compiled-code cache. They import nothing of nvsc but each other.
BASE = {"nvsc.errors", "nvsc.registry", "nvsc.seeding", "nvsc.files", "nvsc.jit"}
#: The layers below the top package: the control laws, the models, the transports, the
#: scenario files.
LOWER = ("controllers", "plants", "transport", "scenarios")


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every module ``path`` imports (absolute names), with its line, wherever it stands."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def _modules(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


def _under(name: str, pkg: str) -> bool:
    return name == pkg or name.startswith(pkg + ".")


@pytest.mark.parametrize("pkg", LOWER)
def test_lower_layers_import_only_the_base_of_nvsc(pkg):
    bad = [f"{p.relative_to(ROOT)}:{line}: {name}"
           for p in _modules(pkg) for line, name in _imports(p)
           if (_under(name, "nvsc") and name not in BASE) or _under(name, "nvsc_cli")]  # fmt: skip
    assert bad == []


def test_the_base_imports_nothing_of_nvsc_above_it():
    bad = []
    for mod in BASE:
        path = ROOT / (mod.replace(".", "/") + ".py")
        bad += [f"{mod}:{line}: {name}" for line, name in _imports(path)
                if _under(name, "nvsc") and name not in BASE]  # fmt: skip
    assert bad == []


def test_no_library_module_imports_the_cli():
    bad = [f"{p.relative_to(ROOT)}:{line}: {name}"
           for pkg in ("nvsc", *LOWER) for p in _modules(pkg)
           for line, name in _imports(p) if _under(name, "nvsc_cli")]  # fmt: skip
    assert bad == []


def test_the_checker_sees_a_violation(tmp_path):
    # The contract must be able to fail: an upward import is found, wherever it stands.
    bad = tmp_path / "m.py"
    bad.write_text("def f():\n    from nvsc.sim import simulate\n    return simulate\n")
    assert (2, "nvsc.sim") in _imports(bad)
