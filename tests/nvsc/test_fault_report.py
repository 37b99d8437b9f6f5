"""The fault campaign's report: tables per transport and placement, kept and judged."""

from __future__ import annotations

from pathlib import Path

from nvsc.campaigns import faults as rel

HEAD = ("| fault | frames injected | rejected by the plant (by reason) | applied while invalid | "
        "plant hold ticks | controller ticks with a stale source | bus load | collision | "
        "min gap (m) |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n")  # fmt: skip


def _table(tname: str, where: str, link: str, applied: int, collided: bool) -> str:
    return (f"### {tname} (speed 0.5, placement {where}): {link} link of vehicle 2\n\n" + HEAD
            + f"| drop (DoS) | 200 | 0 (-) | **{applied}** | 198 | 7 | 8 % | "
            f"{'yes' if collided else 'no'} | 6.255 |")  # fmt: skip


def test_the_verdict_names_the_transport_placement_and_link_of_a_collision() -> None:
    tables = "\n\n".join([_table("CAN udp_multicast", "side", "command", 0, False),
                          _table("CAN udp_multicast", "node", "state", 0, True)])  # fmt: skip
    assert rel.verdict_of(tables) == (True, ["CAN udp_multicast node, state link: drop (DoS)"])
    bad = _table("zenoh", "vehicle", "command", 3, False)
    assert rel.verdict_of(bad) == (False, [])
    # Reports of earlier versions had no placement in their headings.
    old = _table("zenoh", "x", "command", 0, True).replace(", placement x", "")
    assert rel.verdict_of(old) == (True, ["zenoh, command link: drop (DoS)"])


def test_a_transport_not_redone_keeps_all_its_tables() -> None:
    report = ("## Faults and attacks\n\n" + "\n\n".join(
        _table(t, p, lk, 0, False) for t in ("CAN udp_multicast", "zenoh")
        for p in ("node", "side") for lk in ("command", "state"))
        + "\n\n## Process faults\n\n| CAN udp_multicast | 200 | 200 | yes | -1.0 |\n")  # fmt: skip
    blocks, rows = rel.kept_tables(report, "zenoh")
    assert len(blocks) == 4 and all(b.startswith("### zenoh (speed") for b in blocks)
    assert [b.split("placement ")[1][:4] for b in blocks] == ["node", "node", "side", "side"]
    assert rows == []


def test_the_campaign_counts_its_runs_per_placement() -> None:
    c = rel.Campaign(Path("x.md"), only="faults", transports=("can",),
                     placements=("node", "side"))  # fmt: skip
    per = len(rel.COMMAND_FAULTS) + len(rel.STATE_FAULTS)
    assert c.runs() == 2 * per + 1
    assert rel.Campaign(Path("x.md"), only="faults").runs() == len(rel.TRANSPORTS) * (per + 1)
