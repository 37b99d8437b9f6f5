"""The run's real-time verdict from its bus figures (``bus.max_miss_rate``)."""

from __future__ import annotations

import pytest

from nvsc.runtime.merge import real_time


def _bus(rate: float, skipped: dict[str, int]) -> dict:
    return {"deadline_misses": {"count": 0, "rate": rate}, "skipped_controller_ticks": skipped}


@pytest.mark.parametrize(
    ("rate", "skipped", "held"),
    [
        (0.0, {"1": 0, "2": 0}, True),
        (0.001, {"1": 0}, True),  # at the bound: held
        (0.0010001, {"1": 0}, False),
        (0.0, {"1": 0, "2": 3}, False),  # a skipped tick alone is enough
        (0.5, {"1": 2}, False),
    ],
)
def test_real_time_is_held_within_the_miss_rate_and_without_skipped_ticks(
    rate: float, skipped: dict[str, int], held: bool
) -> None:
    rt = real_time(_bus(rate, skipped), 0.001)
    assert rt["held"] is held and (rt["why"] is None) is held
    assert rt["skipped_ticks"] == sum(skipped.values()) and rt["miss_rate"] == rate


def test_the_verdict_names_both_causes() -> None:
    rt = real_time(_bus(0.25, {"1": 2, "3": 1}), 0.001)
    assert rt["why"] == (
        "deadline misses 25.000 % of the commands the proxy let through "
        "(bus.max_miss_rate 0.1 %); 3 controller ticks skipped (woke a whole period late)"
    )
