"""Fuzzed scenario files: every one either loads and builds, or fails with one line that
names the file (and the key), exit code 2. Never a traceback."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import tomli_w
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nvsc_cli.main import cli
from scenarios import dump_toml, load_scenario

BASE = tomllib.loads(dump_toml(load_scenario("paper-dos", env={})))


def _paths(d: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.append(key)
        if isinstance(v, dict):
            out += _paths(v, key + ".")
    return out


PATHS = _paths(BASE)
scalars = (
    st.integers(-(2**63), 2**63 - 1)
    | st.floats(allow_nan=False, allow_infinity=False, width=64)
    | st.text(max_size=8)
    | st.booleans()
)
values = scalars | st.lists(scalars, max_size=4) | st.lists(st.lists(scalars, max_size=3),
                                                             max_size=3)  # fmt: skip
mutation = st.tuples(
    st.sampled_from(["replace", "delete", "unknown"]), st.sampled_from(PATHS), values
)


def _mutate(doc: dict, op: str, path: str, value: object) -> None:
    *parents, last = path.split(".")
    node = doc
    for p in parents:
        node = node[p]
    if op == "replace":
        node[last] = value
    elif op == "delete":
        node.pop(last, None)
    else:
        node[last + "_typo"] = value


EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "120"))
SLOW_OK = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=SLOW_OK)
@given(muts=st.lists(mutation, min_size=1, max_size=3))
def test_fuzzed_scenario_files_fail_cleanly(tmp_path: Path, muts: list) -> None:
    doc = tomllib.loads(tomli_w.dumps(BASE))
    for op, path, value in muts:
        try:
            _mutate(doc, op, path, value)
        except (KeyError, TypeError, AttributeError):
            continue  # an earlier mutation removed or replaced the parent table
    f = tmp_path / "fuzz.toml"
    try:
        f.write_text(tomli_w.dumps(doc))
    except (TypeError, ValueError):
        return  # not representable in TOML (e.g. mixed arrays tomli_w refuses)
    r = CliRunner().invoke(cli, ["check", str(f), "--no-run", "--json"], env={"NVSC_SEED": None},
                           catch_exceptions=False)  # fmt: skip
    if r.exit_code == 0:
        return
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    assert "fuzz.toml" in lines[0], lines[0]


def test_syntax_errors_name_the_file(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("[scenario\nname = 'x'\n")
    r = CliRunner().invoke(cli, ["check", str(f), "--no-run"], catch_exceptions=False)
    assert r.exit_code == 2 and "broken.toml" in r.output and len(r.output.splitlines()) == 1
