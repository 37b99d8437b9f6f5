"""Human-readable tables of metrics and checks (plain text: stable for golden files)."""

from __future__ import annotations

from typing import Any


def link_name(d: dict[str, Any]) -> str:
    """An attacked link as the reports name it: ``vehicle 2 command``, ``leader broadcast``,
    ``vehicle 2 state to controller 3``."""
    if d["vehicle"] == 0:
        return "leader broadcast"
    to = f" to controller {d['receiver']}" if d.get("receiver") else ""
    return f"vehicle {d['vehicle']} {d['link']}{to}"


def fault_line(f: dict[str, Any]) -> str:
    """A ``[[faults]]`` entry as ``nvsc check`` reads it (:func:`nvsc.checks.fault_summary`)."""
    what = f"{f['mode']}"
    if f["mode"] == "delay":
        what += f" {1e3 * f['delay_s']:g} ms"
        if f["jitter_s"]:
            what += f" (+ up to {1e3 * f['jitter_s']:g} ms)"
    return (f"faults.{f['index']} {link_name(f)} {what}: {f['windows']} windows, "
            f"longest {f['longest_window_s']:.3f} s: {f['verdict']}")  # fmt: skip


def table(headers: list[str], rows: list[list[str]]) -> str:
    """A left-aligned text table with a dashed rule under the header."""
    widths = [
        max(len(h), *(len(r[c]) for r in rows)) if rows else len(h) for c, h in enumerate(headers)
    ]
    line = "  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)).rstrip()
    rule = "  ".join("-" * w for w in widths)
    body = ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    return "\n".join([line, rule, *body])


def _f(v: float | None, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def metrics_text(m: dict[str, Any], timing: bool = True) -> str:
    """The metrics of one run as text."""
    head = (
        f"scenario {m['scenario']}  seed {m['seed']}  controller {m['controller']}  "
        f"timeout {m['timeout_action']}  window [{m['evaluation_window_s'][0]:.2f}, "
        f"{m['evaluation_window_s'][1]:.2f}] s"
    )
    rows = []
    for v in m["min_gap_m"]:
        rows.append(
            [
                v,
                _f(m["min_gap_m"][v], 3),
                _f(m["rms_spacing_error_m"][v], 4),
                _f(m["max_abs_spacing_error_m"][v], 4),
                _f(m["max_abs_velocity_error_mps"][v], 4),
                _f(m["max_abs_accel_error_mps2"][v], 4),
                _f(m["chattering_index"][v], 3),
            ]
        )
    t = table(
        [
            "vehicle",
            "min_gap_m",
            "rms_e_p_m",
            "max|e_p|_m",
            "max|e_v|_m/s",
            "max|e_a|_m/s2",
            "chattering",
        ],
        rows,
    )
    out = [head, t]
    div = m.get("diverged")
    if div:
        out.append(f"DIVERGED: vehicle {div['vehicle']} at {div['t_s']:.3f} s: {div['reason']}; "
                   "the run was stopped there and these figures are not a result")  # fmt: skip
    if m["collisions"]:
        first = ", ".join(f"{c['i']}-{c['j']} at {c['t']:.2f} s" for c in m["collisions"][:6])
        more = f" (+{len(m['collisions']) - 6} more)" if len(m["collisions"]) > 6 else ""
        out.append(f"collisions: {first}{more}")
    else:
        out.append("collisions: none")
    for d in m["dos"]:
        lat = d["detection_latency_s"]
        a1 = "holds" if d["assumption1_holds"] else "fails"
        a2 = "holds" if d["assumption2_holds"] else "fails"
        out.append(
            f"dos {link_name(d)}: {d['n_windows']} windows, "
            f"{100 * d['attacked_fraction']:.1f}% attacked, longest {d['longest_window_s']:.3f} s; "
            f"Assumption 1 {a1} (n0 >= {d['assumption1_n0_required']:.2f}), "
            f"Assumption 2 {a2} (kappa >= {d['assumption2_kappa_required_s']:.3f} s); "
            f"Lemma 1 bound {d['lemma1_bound_s']:.3f} s, {d['lemma1_violations']} windows longer; "
            f"detection latency max {_f(lat['max'])} s ({lat['undetected']} windows too short to detect)"
        )
    if timing and "wall_s" in m:
        out.append(
            f"simulated {m['sim_s']:.1f} s in {m['wall_s']:.3f} s (real-time factor {m['real_time_factor']:.0f})"
        )
    return "\n".join(out)


def check_text(c: dict[str, Any]) -> str:
    """The checks of a scenario as text."""
    out = [f"scenario {c['scenario']}  seed {c['seed']}"]
    rows = []
    for v in c["vehicles"]:
        eig = ", ".join(
            f"{z.real:.3g}{z.imag:+.3g}j" if abs(z.imag) > 1e-12 else f"{z.real:.3g}"
            for z in v["closed_loop_eig_half"]
        )
        rows.append(
            [
                str(v["vehicle"]),
                f"{v['tau_s']:.2f}",
                f"{v['s_i']:.0f}",
                ", ".join(f"{x:.4g}" for x in v["P_eigenvalues"]),
                # Below 1e-12 it is rounding, and differs between BLAS builds: a bound.
                "< 1e-12" if v["are_residual"] < 1e-12 else f"{v['are_residual']:.1e}",
                eig,
            ]
        )
    out.append(
        table(["vehicle", "tau_s", "s_i", "eig(P_i)", "ARE residual", "eig(A - s/2 BB^T P)"], rows)
    )
    crow = []
    for v in c["vehicles"]:
        for k in v["conditions"]:
            crow.append(
                [
                    str(v["vehicle"]),
                    k["condition"],
                    "yes" if k["holds"] else "NO",
                    f"{k['lhs']:.4g}",
                    f"{k['rhs']:.4g}",
                    k["note"],
                ]
            )
    out.append("")
    out.append(table(["vehicle", "condition", "holds", "lhs", "rhs", "note"], crow))
    for d in c["dos"]:
        l1 = d["lemma1"]
        a1, a2 = d["assumption1"], d["assumption2"]
        out.append("")
        out.append(
            f"dos {link_name(d)}: {d['windows']} windows, longest {d['longest_window_s']:.3f} s"
        )
        out.append(
            f"  Assumption 1 (n0 = {a1['n0']:g}, tau_D = {a1['tau_d_s']:g} s): "
            f"{'holds' if a1['holds'] else 'fails'}; needs n0 >= {a1['n0_required']:.3f}"
        )
        out.append(
            f"  Assumption 2 (T = {a2['T']:g}, kappa = {a2['kappa_s']:g} s): "
            f"{'holds' if a2['holds'] else 'fails'}; needs kappa >= {a2['kappa_required_s']:.3f} s"
        )
        out.append(
            f"  Lemma 1 (gamma_1 = {l1['gamma1']:g}, ||A|| = {l1['norm_A']:.3f}): bound {l1['bound_s']:.3f} s; "
            f"{len(l1['windows_exceeding'])} windows longer"
        )
    for f in c.get("faults", ()):
        out.append("")
        out.append(fault_line(f))
    sp = c.get("sampling")
    if sp:
        out.append("")
        top = sp["largest_stable_period_s"]
        out.append(f"sampled loop: control period {sp['control_period_s']:g} s; largest stable "
                   f"period {top:g} s (linearised one-period map, smallest over vehicles)")  # fmt: skip
        cr = sp.get("confirming_run")
        if cr:
            verdict = "diverged" if cr["diverged"] else ("collided" if cr["collided"] else "held")
            out.append(f"  confirming run at {cr['period_s']:g} s without DoS for "
                       f"{cr['duration_s']:g} s: {verdict}, max |e_p| "
                       f"{cr['max_abs_spacing_error_m']:.3g} m")  # fmt: skip
    return "\n".join(out)


def bus_text(b: dict[str, Any]) -> str:
    """The bus figures of a run as text."""
    rows = []
    for name, lk in b["links"].items():
        rows.append(
            [
                name,
                str(lk["sent"]),
                str(lk["forwarded"]),
                str(lk["dropped"]),
                str(lk.get("accepted", "-")),
                str(lk.get("invalid", "-")),
                str(lk.get("stale", "-")),
            ]
        )
    t = table(["link", "sent", "forwarded", "dropped", "accepted", "invalid", "stale"], rows)
    lat = b["latency_us"]
    dm = b["deadline_misses"]
    out = [
        t,
        f"controller-to-plant latency: p50 {_f(lat['p50'], 0)} us, p99 {_f(lat['p99'], 0)} us, "
        f"max {_f(lat['max'], 0)} us over {lat['n']} commands",
        f"deadline misses (not caused by the attack): {dm['count']} ({100 * dm['rate']:.3f} %)",
        "controller ticks computed with a stale frame: "
        + ", ".join(f"{v}: {n}" for v, n in b["stale_controller_ticks"].items()),
    ]
    lc = b.get("latency_clock") or {}
    if lc.get("cross_host_commands"):
        out.insert(2, f"  of which {lc['cross_host_commands']} crossed hosts: on this host's "
                   "clock through the measured offsets, within "
                   f"{_f(lc['uncertainty_us'], 0)} us")  # fmt: skip
    skipped = {v: n for v, n in b.get("skipped_controller_ticks", {}).items() if n}
    if skipped:
        out.append("controller ticks skipped (woke a whole period late): "
                   + ", ".join(f"{v}: {n}" for v, n in skipped.items()))  # fmt: skip
    worst = max(
        ((n, v["p99"]) for n, v in b["lateness_us"].items() if v["p99"] is not None),
        key=lambda t: t[1],
        default=None,
    )
    if worst is not None:
        out.append(f"wake-up lateness: worst p99 {worst[1]:.0f} us ({worst[0]})")
    for side, ld in b.get("bus_load", {}).items():
        top = ld.get("busiest")
        if ld.get("channels", 1) > 1 and top is not None:
            out.append(
                f"{side} side: {ld['frames']} frames on {ld['channels']} channels, busiest "
                f"{top['channel']} at {100 * top['share_of_500kbit']:.1f} % CAN load of 500 kbit/s"
            )
        else:
            out.append(f"{side} side: {ld['frames']} frames, CAN load "
                       f"{100 * ld['share_of_500kbit']:.1f} % of 500 kbit/s")  # fmt: skip
    sec = b.get("security") or {}
    if sec.get("alerts"):
        kinds = ", ".join(f"{k} {v}" for k, v in sec["by_kind"].items())
        where = ", ".join(f"{k}: {v}" for k, v in sec["by_link"].items())
        out.append(f"SECURITY ALERTS: {sec['alerts']} ({kinds}; conflict = two different valid "
                   f"frames for one tick, mac = a frame without a valid MAC, rate = a flood, implausible = "
                   f"a state its source cannot have reached, unknown = "
                   f"an identifier no node of the run sends on that channel) "
                   f"on {where}")  # fmt: skip
    rt = b.get("real_time")
    if rt is not None and not rt["held"]:
        out.append(f"REAL TIME NOT HELD: {rt['why']}; these figures are an overloaded "
                   "machine's, not the platoon's")  # fmt: skip
    return "\n".join(out)
