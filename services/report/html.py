"""The diagnosis report as one self-contained HTML page: inline CSS, inline SVG plots,
no script and nothing fetched. Every figure a reader (or a test) may want to take out
again is also in a ``data-*`` attribute of its row or cell, in plain numbers.
"""

from __future__ import annotations

import math
import shlex
from datetime import UTC, datetime
from html import escape

import numpy as np

from dashboards.report_plots import PRIORITY_COLOURS, Marker, Series, boiler_svg
from services.report.content import BoilerReport, Report
from services.report.voyage import Voyage
from twin_core.twin import explain
from twin_core.twin.alarms.episodes import Figures, is_activation

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:2em auto;
max-width:70em;color:#212529;line-height:1.4;padding:0 1em}
h1{font-size:1.6em;margin-bottom:.2em}h2{border-bottom:2px solid #dee2e6;margin-top:2em}
h3{margin-top:1.5em}table{border-collapse:collapse;margin:.5em 0 1em;font-size:.9em}
th,td{border:1px solid #dee2e6;padding:.25em .5em;text-align:left;vertical-align:top}
th{background:#f1f3f5}td.num{text-align:right;font-variant-numeric:tabular-nums}
.prio{display:inline-block;padding:0 .4em;border-radius:.3em;color:#fff;font-size:.85em}
.first-out td{font-weight:600}.chain{font-family:ui-monospace,monospace;font-size:.9em}
.note{color:#6c757d;font-size:.9em}code{background:#f1f3f5;padding:0 .2em}
.ok{color:#2b8a3e}.bad{color:#c92a2a}figure{margin:0}svg{max-width:100%;height:auto}
"""


def _utc(unix_s: float | None) -> str:
    if unix_s is None or not math.isfinite(unix_s):
        return "—"
    return datetime.fromtimestamp(unix_s, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _num(x: float, spec: str = ".1f") -> str:
    return "—" if x is None or not math.isfinite(x) else format(x, spec)


def _prio(p: str) -> str:
    colour = PRIORITY_COLOURS.get(p, "#495057")
    return f'<span class="prio" style="background:{colour}">{escape(p)}</span>'


def _header(v: Voyage) -> str:
    vessels = sorted({b.vessel for b in v.boilers})
    models = sorted({b.model for b in v.boilers})
    rows = [
        ("vessel", ", ".join(vessels)),
        ("boilers", ", ".join(b.boiler for b in v.boilers)),
        ("run", v.run),
        ("model", ", ".join(models)),
        ("software version", ", ".join(sorted({w.software_version for w in v.writers}))),
        ("sensor time", f"{v.t0_s:.1f} s … {v.t1_s:.1f} s ({v.t1_s - v.t0_s:.1f} s)"),
    ]
    for w in v.writers:
        rows.append(
            (f"{w.role} (on {w.host})", f"{_utc(w.started_unix_s)} → {_utc(w.ended_unix_s)}")
        )
    if v.other_runs:
        rows.append(("other runs in the store", ", ".join(v.other_runs)))
    body = "".join(
        f'<tr data-field="{escape(k)}"><th>{escape(k)}</th><td>{escape(val)}</td></tr>'
        for k, val in rows
    )
    rrd = v.recording
    if rrd is None:
        where = '<p class="note">No rerun recording was named by this run.</p>'
    else:
        q = shlex.quote(rrd)
        where = (
            f'<p>The recording: <a href="file://{escape(rrd)}" data-recording="{escape(rrd)}">'
            f"<code>{escape(rrd)}</code></a>. Open it with <code>rerun {escape(q)}</code>, or on a "
            "server without a display, offline, with <code>boiler-twin view "
            f"{escape(q)}</code> (rerun's web viewer on 127.0.0.1; docs/recording.md).</p>"
        )
    title = f"Diagnosis report: {', '.join(vessels)}, run {v.run}"
    store = f'<p class="note">From the voyage store <code>{escape(str(v.root))}</code>.</p>'
    return f"<h1>{escape(title)}</h1>{store}<table>{body}</table>{where}"


def _node(model_signals: dict[str, tuple[str, ...]], node: str) -> str:
    shown = model_signals.get(node)
    return f"{node} ({', '.join(shown)})" if shown else node


def _arrow(direction: int) -> str:
    return {1: "↑", -1: "↓"}.get(direction, "?")


def _chain_html(chain: explain.Chain, signals: dict[str, tuple[str, ...]]) -> str:
    parts = [f"{escape(_node(signals, chain[0].node))} {_arrow(chain[0].direction)}"]
    for s in chain[1:]:
        via = "governor " if s.via == "governor" else ""
        sign = "+" if s.sign > 0 else "−"
        parts.append(f" —{via}({sign})→ {escape(_node(signals, s.node))} {_arrow(s.direction)}")
    text = "".join(parts)
    nodes = " ".join(s.node for s in chain)
    return f'<li class="chain" data-chain="{escape(nodes)}">{text}</li>'


def _chains(chains: tuple[explain.Chain, ...], model: str) -> str:
    if not chains:
        return '<p class="note">No causal chain: the cause is not in the model\'s structure.</p>'
    signals = explain.signals_of(model)
    return "<ul>" + "".join(_chain_html(c, signals) for c in chains) + "</ul>"


def _cause_text(c: explain.Cause) -> str:
    if c.where == "sensor":
        return f"the {c.name} transmitter misreads {c.node}"
    moved = {1: "more", -1: "less", 0: "held"}[c.direction]
    return f"{c.name}: {moved} ({c.node} {_arrow(c.direction) if c.direction else 'held'})"


def _faults(b: BoilerReport) -> str:
    if not b.faults:
        return ""
    rows = []
    for f in b.faults:
        d = f.diagnosis
        onset = f.fault.onset_s
        if d is None:
            named, delay, first = "—", "—", "—"
        else:
            named = f"{d.naming[1]} at {d.naming[0]:.1f} s" if d.naming else "none named it"
            delay = _num(d.delay_s)
            first = f"{d.first[1]} at {d.first[0]:.1f} s" if d.first else "none"
        attrs = (
            f'data-fault="{escape(f.fault.fault_id)}" data-kind="{escape(f.fault.kind)}" '
            f'data-onset="{onset}" '
            f'data-diagnosis="{escape(d.naming[1]) if d and d.naming else ""}" '
            f'data-diagnosis-t="{d.naming[0] if d and d.naming else ""}" '
            f'data-delay="{d.delay_s if d and d.naming else ""}"'
        )
        cause = escape(_cause_text(f.cause)) if f.cause else "not known to the report"
        rows.append(
            f"<tr {attrs}><td>{escape(f.fault.fault_id)}</td><td>{escape(f.fault.kind)} "
            f"{escape(f.fault.target)} {_num(f.fault.magnitude, 'g')}</td>"
            f'<td class="num">{_num(onset)}</td><td class="num">{_num(f.fault.end_s)}</td>'
            f"<td>{escape(first)}</td><td>{escape(named)}</td><td class='num'>{delay}</td>"
            f"<td>{cause}{_chains(f.chains, b.voyage.model)}</td></tr>"
        )
    head = (
        "<tr><th>fault</th><th>kind, target, magnitude</th><th>onset [s]</th><th>end [s]</th>"
        "<th>first alarm after</th><th>diagnosis (first alarm naming it)</th>"
        "<th>delay [s]</th><th>cause and causal chain</th></tr>"
    )
    return (
        "<h3>Fault truths (the simulator's)</h3>"
        f'<table class="faults">{head}{"".join(rows)}</table>'
    )


def _diagnosed(b: BoilerReport) -> str:
    if not b.diagnosed:
        return '<p class="note">No episode with an alarm that blames a process or sensor fault.</p>'
    items = []
    for d in b.diagnosed:
        items.append(
            f'<li data-episode="{d.episode.number}" data-alarm="{escape(d.alarm)}">'
            f"episode {d.episode.number} ({d.episode.start_s:.1f} s): <b>{escape(d.alarm)}</b> at "
            f"{d.t_s:.1f} s blames {escape(_cause_text(d.cause))}"
            f"{_chains(d.chains, b.voyage.model)}</li>"
        )
    return "<h3>Diagnosed fault episodes</h3><ul>" + "".join(items) + "</ul>"


def _timeline(b: BoilerReport) -> str:
    if not b.voyage.transitions:
        return '<p class="note">No alarm transition.</p>'
    first = {(e.first_out.t_s, e.first_out.alarm): e.number for e in b.episodes}
    member = {(r.t_s, r.alarm): e.number for e in b.episodes for r in e.raised}
    rows = []
    for x in b.voyage.transitions:
        act = is_activation(x.state, x.previous)
        ep = member.get((x.t_s, x.alarm)) if act else None
        fo = act and (x.t_s, x.alarm) in first
        cls = ' class="first-out"' if fo else ""
        rows.append(
            f'<tr{cls} data-t="{x.t_s}" data-alarm="{escape(x.alarm)}" '
            f'data-state="{escape(x.state)}" data-episode="{ep or ""}" data-first-out="{int(fo)}">'
            f'<td class="num">{x.t_s:.1f}</td><td>{escape(x.alarm)}</td>'
            f"<td>{_prio(x.priority)}</td>"
            f"<td>{escape(x.previous)} → {escape(x.state)}</td><td>{ep or ''}</td>"
            f"<td>{'★ first-out' if fo else ''}</td><td>{escape(x.message)}</td></tr>"
        )
    head = (
        "<tr><th>t [s]</th><th>alarm</th><th>priority</th><th>transition</th><th>episode</th>"
        "<th></th><th>message</th></tr>"
    )
    return f'<table class="timeline">{head}{"".join(rows)}</table>'


def _figures(f: Figures, scope: str) -> str:
    p, iv = f.performance, f.intervals
    cells = [
        ("activations", str(p.activations), p.activations),
        ("alarms per 10 min, mean over the span", f"{p.rate_per_10min:.2f}", p.rate_per_10min),
        ("alarms per 10 min, mean of fixed intervals", f"{iv.mean:.2f}", iv.mean),
        ("peak in a fixed 10-min interval", str(iv.peak), iv.peak),
        ("peak in any 10 min (sliding)", str(p.peak_per_10min), p.peak_per_10min),
        ("10-min intervals", str(len(iv.counts)), len(iv.counts)),
        ("intervals in flood (> 10)", f"{100 * iv.flood_share:.0f} %", 100 * iv.flood_share),
        ("time in flood (sliding)", f"{p.time_in_flood_s:.0f} s", p.time_in_flood_s),
        ("standing at the end", str(len(f.standing)), len(f.standing)),
        ("shelved, suppressed or out of service at the end", str(len(f.hidden)), len(f.hidden)),
        ("chattering (≥ 3 in 60 s)", str(len(p.chattering)), len(p.chattering)),
    ]
    rows = "".join(
        f'<tr data-figure="{escape(k)}" data-value="{v}"><th>{escape(k)}</th>'
        f'<td class="num">{escape(t)}</td></tr>'
        for k, t, v in cells
    )
    extra = []
    if f.standing:
        extra.append(
            "<p>Standing: "
            + ", ".join(
                f'<span data-standing="{escape(s.alarm)}">{escape(s.alarm)} ({escape(s.state)} '
                f"since {s.since_s:.1f} s)</span>"
                for s in f.standing
            )
            + "</p>"
        )
    if p.chattering:
        extra.append(
            "<p>Chattering: "
            + ", ".join(
                f'<span data-chattering="{escape(s)}">{escape(s)} ({c} in 60 s)</span>'
                for s, c in p.chattering
            )
            + "</p>"
        )
    if p.most_frequent:
        top = "".join(
            f'<tr data-top="{escape(s)}" data-count="{c}"><td>{escape(s)}</td>'
            f'<td class="num">{c}</td><td class="num">{100 * sh:.0f} %</td></tr>'
            for s, c, sh in p.most_frequent
        )
        extra.append(
            "<table><tr><th>top contributors</th><th>activations</th><th>share</th></tr>"
            f"{top}</table>"
        )
    return f'<table class="figures" data-scope="{escape(scope)}">{rows}</table>{"".join(extra)}'


def _plot(b: BoilerReport) -> str:
    s = b.voyage.states
    if "t_s" not in s or s["t_s"].size == 0:
        return '<p class="note">No state kept for this boiler.</p>'
    t = s["t_s"]

    def series(name: str, label: str, unit: str) -> Series:
        nan = np.full(t.size, np.nan)
        return Series(label, unit, t, s.get(name, nan), s.get(f"{name}_std", nan))

    first = {(e.first_out.t_s, e.first_out.alarm) for e in b.episodes}
    markers = [
        Marker(r.t_s, r.alarm, r.priority, (r.t_s, r.alarm) in first)
        for e in b.episodes
        for r in e.raised
    ]
    svg = boiler_svg(
        f"{b.voyage.vessel}/{b.voyage.boiler}",
        f"{b.voyage.vessel}/{b.voyage.boiler}: estimates with 90 % bands, alarm activations "
        "(solid: first-out)",
        series("drum_pressure", "pressure estimate", "bar(g)"),
        series("drum_level", "level estimate", "mm"),
        _panels([series(n, n, "1") for n in b.disturbances]),
        markers,
    )
    note = (
        f'<p class="note">{t.size} of {b.voyage.states_total} states drawn.</p>'
        if t.size < b.voyage.states_total
        else ""
    )
    return f'<figure data-plot="{escape(b.voyage.boiler)}">{svg}</figure>{note}'


def _panels(series: list[Series]) -> list[tuple[str, list[Series]]]:
    """Additive disturbances (about 0: ``d_leak``, ``d_p``) apart from gains (about 1:
    ``g_fuel``, ``g_feed``), so neither is squashed against the other."""
    additive = [s for s in series if not s.label.startswith("g_")]
    gains = [s for s in series if s.label.startswith("g_")]
    out = [("additive disturbances [1]", additive), ("gains [1]", gains)]
    return [(label, panel) for label, panel in out if panel]


def _boiler(b: BoilerReport) -> str:
    v = b.voyage
    return (
        f'<section class="boiler" id="boiler-{escape(v.boiler)}" data-boiler="{escape(v.boiler)}">'
        f"<h2>{escape(v.vessel)}/{escape(v.boiler)} ({escape(v.model)})</h2>"
        f'<p class="note">Alarms: {escape(b.alarm_set_note)}; episodes: activations within '
        f"{b.alarm_set.first_out_window_s:g} s of the one before.</p>"
        f"{_plot(b)}{_faults(b)}{_diagnosed(b)}"
        f"<h3>Alarm performance</h3>{_figures(b.figures, v.boiler)}"
        f"<h3>Alarm timeline</h3>{_timeline(b)}</section>"
    )


def render(r: Report) -> str:
    """The whole page."""
    v = r.voyage
    defs = (
        '<p class="note">Figures after EEMUA 191 (docs/report.md): an activation is a change '
        "into unack from normal, rtn_unack or a mode; a flood is more than 10 activations in "
        "10 minutes; an alarm chatters with 3 or more activations within 60 s; a standing "
        "alarm is active (unack or acked) at the end.</p>"
    )
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>{escape(f'Diagnosis report, run {v.run}')}</title>"
        f"<style>{CSS}</style></head><body>{_header(v)}"
        f"<h2>Alarm performance of the run</h2>{defs}{_figures(r.figures, 'run')}"
        f"{''.join(_boiler(b) for b in r.boilers)}"
        '<p class="note">Made by <code>boiler-twin report</code>.</p></body></html>\n'
    )
