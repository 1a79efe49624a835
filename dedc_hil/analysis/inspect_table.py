"""`dedc-hil inspect`'s table: the report dict of `inspect.inspect_log` for people to read."""

from __future__ import annotations

from typing import Any


def _g(x: float | None, unit: str = "", digits: int = 4) -> str:
    if x is None:
        return "-"
    return f"{x:.{digits}g}{unit}"


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n} B"


def recovery_lines(report: dict[str, Any]) -> list[str]:
    """What a truncated log gave up, one line per damaged file (empty when all complete)."""
    lines = []
    for f in report["files"]:
        if not f["complete"]:
            lines.append(
                f"TRUNCATED {f['path']}: readable to byte {f['good_bytes']} of {f['size_bytes']}"
                f" ({f['chunks']} whole chunks): {f['error'] or 'no footer'}"
            )
    if lines:
        c = report["cycles"]
        upto = "" if not c["count"] else f", up to seq {c['last_seq']} (t = {c['t_last_s']:.3f} s)"
        lines.append(f"recovered {c['count']} cycles{upto}")
    return lines


def format_table(report: dict[str, Any]) -> str:
    out: list[str] = []
    add = out.append
    files = report["files"]
    complete = sum(f["complete"] for f in files)
    size = sum(f["size_bytes"] for f in files)
    where = files[0]["path"] if len(files) == 1 else f"{files[0]['path']} .. ({len(files)} files)"
    add(f"log        {where}, {_size(size)}, {complete}/{len(files)} complete")
    meta = report["metadata"] or {}
    add(
        f"scenario   {meta.get('scenario', '-')}   mode {meta.get('mode', '-')}   "
        f"dedc-hil {meta.get('version', '-')}"
    )
    out.extend(recovery_lines(report))
    c = report["cycles"]
    if c["count"]:
        add(
            f"cycles     {c['count']} (seq {c['first_seq']}..{c['last_seq']}), "
            f"{c['n_links']} links, {_g(c['duration_s'], ' s', 6)}"
        )
    else:
        add("cycles     none")
    r = report["rate"]
    add(
        f"rate       nominal {_g(r['nominal_hz'], ' Hz', 6)} (period {_g(r['period_s'], ' s')})"
        f", measured {_g(r['measured_hz'], ' Hz', 6)} (log time {r['log_time']})"
    )
    tm = report["timing"]
    if tm:
        for name, label in (("late_us", "lateness"), ("exec_us", "execution")):
            s = tm[name]
            add(
                f"{label:<10} p50 {_g(s['p50'], ' us')}  p99 {_g(s['p99'], ' us')}  "
                f"max {_g(s['max'], ' us')}  ({s['count']} cycles)"
            )
        o = tm["overruns"]
        add(
            f"overruns   {o['events']} events, {o['skipped_cycles']} cycles skipped, "
            f"{o['exec_over_period']} cycles with exec > period"
        )
    g = report["seq_gaps"]
    if g["count"] or g["backwards"]:
        first = g["first"][0] if g["first"] else None
        where = f" (first after seq {first['after_seq']})" if first else ""
        add(
            f"seq gaps   {g['count']} gaps, {g['missing_cycles']} cycles missing, "
            f"{g['backwards']} backwards{where}"
        )
    else:
        add("seq gaps   none")
    m = report["missed_tpdo"]
    if m["cycles"]:
        links = ", ".join(f"link {j + 1}: {n}" for j, n in enumerate(m["per_link"]))
        add(f"missed     TPDO held in {m['cycles']} cycles ({links})")
    else:
        add("missed     no TPDO missed")
    add("topics     " + "  ".join(f"{t} {n}" for t, n in report["topics"].items()))
    ev = report["events"]
    levels = ", ".join(f"{k} {v}" for k, v in ev["by_level"].items()) or "none"
    add(f"events     {ev['count']} ({levels}), {ev['faults']} faults")
    for e in ev["listed"]:
        add(f"  {e['t_s']:10.3f} s  {e['level']:<7} {e['name']}: {e['message']}")
    if ev["more"]:
        add(f"  ... {ev['more']} more")
    ctl = report["control"]
    if ctl:
        add(f"control    (after = t >= {ctl['after_s']:g} s)")
        add("  link  track max  track rms  after max  after rms  D_hat final  |u| max  saturated")
        for p in ctl["per_link"]:
            add(
                f"  {p['link']:<4}  {_g(p['tracking_max_rad']):>9}  {_g(p['tracking_rms_rad']):>9}"
                f"  {_g(p['tracking_after_max_rad']):>9}  {_g(p['tracking_after_rms_rad']):>9}"
                f"  {_g(p['d_hat_final_A'], ' A'):>11}  {_g(p['u_max_A'], ' A'):>7}"
                f"  {_g(p['saturated_s'], ' s')} ({100 * p['saturated_fraction']:.1f} %)"
            )
        add("  (tracking error q_ref - q in rad)")
        if ctl["pairs"]:
            add("  pair  disagree max  rms        final  (|q_i - q_j|, rad)")
            for p in ctl["pairs"]:
                i, j = p["links"]
                add(
                    f"  {i}-{j:<3} {_g(p['max_rad']):>12}  {_g(p['rms_rad']):>9}  "
                    f"{_g(p['final_rad']):>9}"
                )
    tr = report["truth"]
    if tr:
        add(
            f"truth      {tr['count']} samples, t {_g(tr['t_first_s'])}..{_g(tr['t_last_s'])} s,"
            f" final q {', '.join(_g(x) for x in tr['q_final_rad'])} rad"
        )
    return "\n".join(out)
