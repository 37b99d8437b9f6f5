"""Scenario files: validation errors, precedence, round trip, fuzzed overrides."""

from __future__ import annotations

import string
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nvsc.errors import ConfigError, NvscError
from scenarios import SCENARIOS, dump_toml, load_scenario
from scenarios.loader import parse_value


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_builtins_exist_and_load():
    for name in ("paper-nodos", "paper-dos", "paper-dos-zim", "paper-table2"):
        assert name in SCENARIOS
        sc = load_scenario(name, env={})
        assert sc.scenario.name == name


def test_unknown_key_names_file_and_key(tmp_path):
    p = write(tmp_path, "[controller]\nk_uu = 3\n")
    with pytest.raises(ConfigError) as e:
        load_scenario(p, env={})
    assert str(e.value).startswith(f"{p}: controller.k_uu: unknown key")


def test_wrong_type_and_range(tmp_path):
    with pytest.raises(ConfigError, match=r"timing.plant_step_s: expected a number, got a string"):
        load_scenario(write(tmp_path, '[timing]\nplant_step_s = "fast"\n'), env={})
    with pytest.raises(ConfigError, match=r"scenario.duration_s: must be > 0, got -1"):
        load_scenario(write(tmp_path, "[scenario]\nduration_s = -1\n"), env={})
    with pytest.raises(ConfigError, match=r"topology.kind: must be one of"):
        load_scenario(write(tmp_path, '[topology]\nkind = "STAR"\n'), env={})
    with pytest.raises(ConfigError, match=r"controller.k_u: expected 3 positive numbers"):
        load_scenario("paper-dos", ["controller.k_u=[1, 2]"], env={})
    with pytest.raises(ConfigError, match=r"integer multiple"):
        load_scenario("paper-dos", ["timing.control_period_s=0.0015"], env={})


def test_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_scenario(write(tmp_path, "[scenario\n"), env={})
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml", env={})


def test_topology_without_spanning_tree_is_reported(tmp_path):
    from nvsc.setup import build_setup

    sc = load_scenario(
        "paper-nodos",
        ["topology.kind=explicit", "platoon.n_followers=2", "platoon.initial_position_error_m=[]",
         "platoon.initial_velocity_error_mps=[]", "topology.matrix=[[0,0,0],[1,0,0],[0,0,0]]"],
        env={},
    )  # fmt: skip
    with pytest.raises(NvscError, match="no spanning tree"):
        build_setup(sc)


def test_precedence_cli_over_env_over_file():
    env = {"NVSC_CONTROLLER__PSI": "3.0", "NVSC_SEED": "7"}
    sc = load_scenario("paper-dos", env=env)
    assert sc.controller.psi == 3.0 and sc.scenario.seed == 7
    sc = load_scenario("paper-dos", ["controller.psi=5"], seed=9, env=env)
    assert sc.controller.psi == 5.0 and sc.scenario.seed == 9
    with pytest.raises(ConfigError) as e:
        load_scenario("paper-dos", env={"NVSC_CONTROLLER__NOPE": "1"})
    assert str(e.value).startswith("NVSC_CONTROLLER__NOPE: controller.nope: unknown key")
    with pytest.raises(ConfigError, match=r"^--set: controller.psi: must be > 0"):
        load_scenario("paper-dos", ["controller.psi=0"], env={})


def test_set_into_array_of_tables():
    sc = load_scenario("paper-dos", ["dos.links.0.duty_max=0.3"], env={})
    assert sc.dos.links[0].duty_max == 0.3
    with pytest.raises(ConfigError, match=r"dos.links.3: no element 3"):
        load_scenario("paper-dos", ["dos.links.3.duty_max=0.3"], env={})
    assert load_scenario("paper-dos", ["dos.links=[]"], env={}).dos.links == []


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_round_trip_of_the_resolved_toml(tmp_path, name):
    sc = load_scenario(name, env={})
    p = tmp_path / "r.toml"
    p.write_text(dump_toml(sc))
    again = load_scenario(p, env={})
    assert again == sc


def test_preset_applies_and_explicit_keys_win():
    t2 = load_scenario("paper-table2", env={})
    assert t2.controller.psi == 1000.0 and t2.controller.k_eta == 1000.0
    t2b = load_scenario("paper-table2", ["controller.psi=20"], env={})
    assert t2b.controller.psi == 20.0 and t2b.controller.k_u == [1000.0] * 3


keys = st.sampled_from(
    ["controller.psi", "controller.k_u", "timing.plant_step_s", "dos.links.0.duty_max",
     "platoon.n_followers", "leader.profile", "scenario.seed", "controller.nope", "x.y",
     "topology.kind", "disturbance.band_hz", "metrics.window_s", "plant.timeout_action"]
)  # fmt: skip
values = st.one_of(
    st.integers(-10, 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(string.ascii_letters + "[]{},.=\"' -_0123456789", max_size=12),
    st.lists(st.floats(-5, 5), max_size=4).map(str),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=keys, value=values)
def test_fuzzed_overrides_either_load_or_fail_with_one_line(key, value):
    try:
        load_scenario("paper-dos", [f"{key}={value}"], env={})
    except ConfigError as exc:
        msg = str(exc)
        assert "\n" not in msg
        assert msg.startswith("--set: ")
        assert key.split(".")[0] in msg


@given(st.integers() | st.floats(allow_nan=False) | st.booleans())
def test_parse_value_reads_toml_scalars(v):
    text = str(v).lower() if isinstance(v, bool) else repr(v)
    if isinstance(v, float) and text in ("inf", "-inf"):
        return
    assert parse_value(text) == v


def test_docs_scenarios_md_is_current():
    from scenarios.docs import render_markdown

    path = Path(__file__).parents[2] / "docs" / "scenarios.md"
    assert path.read_text() == render_markdown(), (
        "run: python -m scenarios.docs > docs/scenarios.md"
    )


@pytest.mark.parametrize("duration", ["0.001", "0.01", "0.0199"])
def test_a_run_shorter_than_two_control_periods_is_refused(duration):
    with pytest.raises(ConfigError, match=r"scenario\.duration_s: must be at least two"):
        load_scenario("paper-dos", [f"scenario.duration_s={duration}"], env={})
    load_scenario("paper-dos", ["scenario.duration_s=0.02", "metrics.window_s=[]"], env={})


def test_the_leaders_broadcast_is_a_state_link_towards_every_controller():
    ok = load_scenario("paper-dos", ['dos.links.0.link="state"', "dos.links.0.vehicle=0"], env={})
    assert ok.dos.links[0].vehicle == 0
    with pytest.raises(ConfigError, match=r"dos\.links\.0\.vehicle: dos\.links\.0\.link must be "
                       '"state" for vehicle 0 \\(the leader has no command link'):  # fmt: skip
        load_scenario("paper-dos", ["dos.links.0.vehicle=0"], env={})
    with pytest.raises(ConfigError, match=r"dos\.links\.0\.receiver: must be 0 for vehicle 0 "
                       r"\(the leader's broadcast is attacked towards every controller\)"):  # fmt: skip
        load_scenario("paper-dos", ['dos.links.0.link="state"', "dos.links.0.vehicle=0",
                                    "dos.links.0.receiver=2"], env={})  # fmt: skip
    with pytest.raises(ConfigError, match=r"dos\.links\.0\.vehicle: must be >= 0, got -1"):
        load_scenario("paper-dos", ["dos.links.0.vehicle=-1"], env={})


def test_a_fault_has_no_receiver():
    with pytest.raises(ConfigError, match=r"faults\.0\.receiver: must be 0: a fault acts on a "
                       "link towards every controller"):  # fmt: skip
        load_scenario("paper-dos", ['faults=[{vehicle=2, link="state", mode="corrupt", '
                                    "receiver=3}]"], env={})  # fmt: skip
