"""MCAP logs: values round-trip exactly; bad files raise LogError."""

from __future__ import annotations

import numpy as np
import pytest

from nvsc.errors import LogError
from nvsc.mcaplog import (
    as_arrays,
    iter_messages,
    metrics_of_message,
    read_metadata,
    write_simulation,
)
from nvsc.metrics import History, compute_metrics
from nvsc.setup import build_setup
from nvsc.sim import simulate
from scenarios import dump_toml, load_scenario


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    sc = load_scenario("paper-dos", ["scenario.duration_s=3", "metrics.window_s=[]"], env={})
    setup = build_setup(sc)
    res = simulate(setup)
    m = compute_metrics(setup, History.of(res), res.wall_s)
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    write_simulation(path, res, m, dump_toml(sc))
    return path, res, m, sc


def test_values_round_trip(logged):
    path, res, m, sc = logged
    st = as_arrays(path, "/vehicle/1/state", ["p_m", "v_mps", "a_mps2"])
    np.testing.assert_array_equal(st["log_time_ns"], res.t_ns)
    np.testing.assert_array_equal(
        np.column_stack([st["p_m"], st["v_mps"], st["a_mps2"]]), res.x[:, 0]
    )
    inp = as_arrays(path, "/vehicle/1/input", ["u_cmd_mps2", "u_applied_mps2", "hold", "dropped"])
    np.testing.assert_array_equal(inp["u_cmd_mps2"], res.u_cmd[:, 0])
    np.testing.assert_array_equal(inp["u_applied_mps2"], res.u_applied[:, 0])
    np.testing.assert_array_equal(inp["hold"], res.hold[:, 0])
    np.testing.assert_array_equal(inp["dropped"], res.dropped[:, 0])
    wins = [msg.data for msg in iter_messages(path, ["/dos/windows"])]
    assert [[w["start_ns"], w["end_ns"]] for w in wins] == res.setup.links[
        0
    ].schedule.windows_ns.tolist()
    (metrics,) = [msg.data for msg in iter_messages(path, ["/run/metrics"])]
    assert None not in metrics.values()  # Foxglove has no nullable type: left out
    assert metrics_of_message(metrics) == m
    meta = read_metadata(path)
    assert meta["scenario"]["toml"] == dump_toml(sc)


def test_foreign_and_broken_files(tmp_path, logged):
    txt = tmp_path / "a.mcap"
    txt.write_text("hello")
    with pytest.raises(LogError, match="not a readable MCAP file"):
        read_metadata(txt)
    with pytest.raises(LogError, match="cannot read"):
        read_metadata(tmp_path / "missing.mcap")
    path = logged[0]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(LogError):
        list(iter_messages(cut))


def test_windows_of_the_leaders_broadcast_and_of_one_receivers_link(tmp_path):
    import json

    from nvsc.logcheck import check_log

    links = ('dos.links=[{vehicle=0, link="state", schedule="windows", windows=[[0.5,1]]}, '
             '{vehicle=2, link="state", receiver=3, schedule="windows", windows=[[1,1.5]]}]')  # fmt: skip
    sc = load_scenario("paper-dos", ["scenario.duration_s=2", "metrics.window_s=[]", links],
                       env={})  # fmt: skip
    setup = build_setup(sc)
    res = simulate(setup)
    path = tmp_path / "run.mcap"
    write_simulation(path, res, compute_metrics(setup, History.of(res), res.wall_s), dump_toml(sc))
    want = [{"vehicle": 0, "link": "state", "start_ns": 500_000_000, "end_ns": 1_000_000_000,
             "duration_s": 0.5},
            {"vehicle": 2, "link": "state", "receiver": 3, "start_ns": 1_000_000_000,
             "end_ns": 1_500_000_000, "duration_s": 0.5}]  # fmt: skip
    assert [m.data for m in iter_messages(path, ["/dos/windows"])] == want
    assert json.loads(read_metadata(path)["run"]["windows"]) == want
    assert check_log(path).problems == ()  # each record valid for its schema
