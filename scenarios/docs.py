"""Render the scenario reference (``docs/scenarios.md``) from the schema itself.

``python -m scenarios.docs > docs/scenarios.md``; a test keeps the file current.
"""

from __future__ import annotations

import dataclasses
import typing

from nvsc.files import SCENARIO_LIMIT
from scenarios.loader import describe_scenarios
from scenarios.schema import MAX_MAGNITUDE, Scenario, iter_fields

HEADER = f"""# Scenario files

A scenario is a TOML file; the built-ins live in `scenarios/builtin/`. Every key below is
optional (its default applies) and every key is checked: an unknown key, a wrong type or an
out-of-range value is a one-line error naming the file and the key (exit code 2). No number
of a scenario, in arrays too, may exceed +-{MAX_MAGNITUDE:g} (SI units): beyond it sums and
products of settings overflow. A scenario file must be a regular file of at most
{SCENARIO_LIMIT // 2**20} MiB (a FIFO, a device or a directory is refused before it is opened). A scenario
whose run would not fit in this machine's free memory is refused with the estimate, naming
the key to change (`scenario.duration_s`, `platoon.n_followers`, a DoS period); relations
the ranges cannot say are checked too (a leader profile that reverses, a braking profile
at 0 m/s^2, an explicit matrix of the wrong shape, attack windows past the longest run,
overlapping leader segments, a `windows` schedule without a window).

Some keys are read by one kind of their section only (marked "read only with" below: a
`windows` schedule's `windows`, a `sinusoidal` leader's `period_s`, an `explicit`
topology's `matrix`, a `delay` fault's `delay_s`). Such a key given a value other than its
default with another kind is an error, since it would be ignored (`start_s` and `end_s` of a
`windows` schedule, say: its windows are the attack). `[[faults]]` and `[[kills]]` act in bus
runs only; `nvsc simulate` and `nvsc sweep` say so on stderr when a scenario has them.

Precedence, highest first: `--set dotted.key=value` and `--seed N` on the command line, then
`NVSC_*` environment variables (`NVSC_SEED`, or the dotted key upper-cased with `__` between
levels: `NVSC_CONTROLLER__PSI=20`, `NVSC_DOS__LINKS__0__DUTY_MAX=0.3`; any other `NVSC_`
name is an error, so that `NVSC_CONTROLLER_PSI` is not ignored), then the file, then
the defaults (an empty scenario file is an error, not the defaults). Values of `--set`
and of the variables are TOML (`[1, 2, 3]`, `true`, `0.5`);
a bare word is a string. Array elements are addressed by index (`dos.links.0.duty_max`).
`nvsc sweep` carries the `NVSC_*` variables of its shell to every run, on any executor
(`NVSC_SEED` is refused there: a row's seed is its `--seeds` value).

`nvsc scenarios show NAME` prints the resolved scenario (every key explicit, the gain preset
applied); that output loads back unchanged.

This file is generated: `python -m scenarios.docs > docs/scenarios.md`.
"""


def _type_name(tp: typing.Any) -> str:
    s = str(tp).replace("typing.", "")
    for a, b in (("<class '", ""), ("'>", ""), ("scenarios.schema.", "")):
        s = s.replace(a, b)
    return s


def render_markdown() -> str:
    """The whole reference as markdown."""
    out = [HEADER, "## Built-in scenarios", "", "| name | description |", "| --- | --- |"]
    out += [f"| `{n}` | {d} |" for n, d in describe_scenarios()]
    hints = typing.get_type_hints(Scenario)
    for f in dataclasses.fields(Scenario):
        cls = hints[f.name]
        title = f"[{f.name}]"
        if typing.get_origin(cls) is list:  # an array of tables, e.g. [[faults]]
            cls = typing.get_args(cls)[0]
            title = f"[[{f.name}]]"
        out += ["", f"## `{title}`", "", (cls.__doc__ or "").strip(), ""]
        out += ["| key | type | default | meaning |", "| --- | --- | --- | --- |"]
        sub = typing.get_type_hints(cls)
        for key, default, meta in iter_fields(cls):
            tp = _type_name(sub.get(key.split(".")[0], ""))
            doc = meta.get("doc", "")
            rng = []
            if meta.get("choices"):
                rng.append("one of " + ", ".join(f"`{c}`" for c in meta["choices"]))
            if meta.get("lo") is not None:
                rng.append(f"{'>' if meta.get('lo_open') else '>='} {meta['lo']:g}")
            if meta.get("hi") is not None:
                rng.append(f"<= {meta['hi']:g}")
            if meta.get("when"):
                rng.append(_when(meta["when"]))
            extra = f" ({'; '.join(rng)})" if rng else ""
            shown = "preset" if default is None else f"`{default!r}`".replace("'", '"')
            out.append(f"| `{f.name}.{key}` | `{tp}` | {shown} | {doc}{extra} |")
    out += ["", "## `[[platoon.vehicles]]` and `[[dos.links]]` entries", ""]
    from scenarios.schema import DosLinkCfg, VehicleCfg

    for name, cls in (("platoon.vehicles", VehicleCfg), ("dos.links", DosLinkCfg)):
        out += [f"### `{name}.N`", "", (cls.__doc__ or "").strip(), ""]
        out += ["| key | default | meaning |", "| --- | --- | --- |"]
        for key, default, meta in iter_fields(cls):
            doc = meta.get("doc", "") + (f" ({_when(meta['when'])})" if meta.get("when") else "")
            out.append(f"| `{key}` | `{default!r}` | {doc} |".replace("'", '"'))
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def _when(when: tuple[str, tuple[str, ...]]) -> str:
    sibling, values = when
    return f"read only with `{sibling}` = " + " or ".join(f"`{v}`" for v in values)


if __name__ == "__main__":
    import sys

    sys.stdout.write(render_markdown())
