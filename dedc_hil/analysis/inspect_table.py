"""`dedc-hil inspect`'s table: the report dict of `inspect.inspect_log` for people to read."""

from __future__ import annotations

from typing import Any

from dedc_hil.analysis.links import MAX_LINKS_EACH, group_label, link_groups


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
            f"overruns   {o['skipped_cycles']} cycles skipped in {report['seq_gaps']['count']} "
            f"seq gaps ({o['events']} overrun warnings: the daemon warns once a second at "
            f"most), {o['exec_over_period']} cycles with exec > period"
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
        links = ", ".join(f"link {j + 1}: {n}" for j, n in enumerate(m["per_link"]) if n)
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
        out.extend(_pair_lines(ctl["pairs"], len(ctl["per_link"])))
        out.extend(_group_lines(ctl))
    tr = report["truth"]
    if tr:
        q = tr["q_final_rad"]
        final = (
            ", ".join(_g(x) for x in q)
            if len(q) <= MAX_LINKS_EACH
            else (f"{_g(min(q))}..{_g(max(q))}")
        )
        add(
            f"truth      {tr['count']} samples, t {_g(tr['t_first_s'])}..{_g(tr['t_last_s'])} s,"
            f" final q {final} rad"
        )
        for src in tr["sources"] or ():
            links = ", ".join(map(str, src["links"]))
            add(
                f"  {src['path']}: links {links} ({src['links_from']}), {src['samples']} samples"
                + ("" if src["complete"] else ", truncated")
            )
        if tr["unmatched"]:
            add(f"  {tr['unmatched']} samples not in every truth log (left out)")
    return "\n".join(out)


def _pair_lines(pairs: list[dict[str, Any]], n_links: int) -> list[str]:
    """Every pair up to six links; beyond, the largest by max (all of them are in --json)."""
    if not pairs:
        return []
    shown = pairs
    if n_links > MAX_LINKS_EACH:
        shown = sorted(pairs, key=lambda p: -p["max_rad"])[:MAX_LINKS_EACH]
    lines = ["  pair   disagree max        rms      final  (|q_i - q_j|, rad)"]
    for p in shown:
        i, j = p["links"]
        lines.append(
            f"  {f'{i}-{j}':<6} {_g(p['max_rad']):>12}  {_g(p['rms_rad']):>9}  "
            f"{_g(p['final_rad']):>9}"
        )
    if len(shown) < len(pairs):
        lines.append(f"  ... the {len(shown)} largest of {len(pairs)} pairs; all of them in --json")
    return lines


def _group_lines(ctl: dict[str, Any]) -> list[str]:
    """Beyond six links, one line per group (analysis/links.py): its worst figures."""
    groups = link_groups(len(ctl["per_link"]))
    if groups is None:
        return []
    lines = ["  group       after max  |u| max  disagree max (within)  saturated"]
    for links in groups:
        rows = [ctl["per_link"][j] for j in links]
        after = [
            r["tracking_after_max_rad"] for r in rows if r["tracking_after_max_rad"] is not None
        ]
        members = {j + 1 for j in links}
        within = [p["max_rad"] for p in ctl["pairs"] if set(p["links"]) <= members]
        lines.append(
            f"  {group_label(links):<11} {_g(max(after, default=None)):>9}"
            f"  {_g(max(r['u_max_A'] for r in rows), ' A'):>7}"
            f"  {_g(max(within, default=None)):>21}"
            f"  {sum(r['saturated_cycles'] for r in rows)} cycles"
        )
    return lines
