"""The security report renders every measured row (the campaign itself runs in
scripts/security.py; the behaviours it measures are tested in tests/transport and
tests/nvsc/runtime)."""

from __future__ import annotations

from nvsc.campaigns.security import ATTACKS, Row, report


def _row(transport: str, i: int) -> Row:
    a = ATTACKS[i]
    return Row(transport, a, 300, "accepted 600, mac 600", "0 state-ticks", 600, "mac 600",
               False, 6.5, 0.001, True, "", 1.2, 0.081 if not a.mac else 0.108,
               3 if a.mac else 2)  # fmt: skip


def test_the_report_has_a_row_per_attack_and_the_costs() -> None:
    rows = [_row(t, i) for t in ("can", "zenoh") for i in range(len(ATTACKS))]
    md = report(rows, {"command MAC (sign)": 3.1}, 7.0, "abc1234")
    table_rows = [ln for ln in md.splitlines() if ln.startswith("| ") and "mac 600" in ln]
    assert len(table_rows) == 2 * len(ATTACKS)
    assert "| can | on | 3 | 1.20 | 10.8 % |" in md and "| zenoh | off | 2 | 1.20 | - |" in md
    assert "command MAC (sign): 3.1 us" in md and "commit abc1234" in md
