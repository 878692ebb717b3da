"""The diagnosis report (services/report, docs/report.md): a real demo's store in, one
HTML page out, its figures checked against the store read independently; the pure
parts (episodes, first-outs, EEMUA figures, causes and chains) on hand-made input; the
page opened in headless Chromium with the network blocked."""

from __future__ import annotations

import math
import os
import sqlite3
import subprocess
import sys
from html.parser import HTMLParser
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from services.store import VoyageStore
from tests.processes import BoilerTwin
from twin_core.model.models import get_model
from twin_core.model.structure import derive
from twin_core.twin import explain
from twin_core.twin.alarms import builtin_alarm_set
from twin_core.twin.alarms.episodes import Change, episodes, figures, intervals, last_states

REPO = Path(__file__).resolve().parents[1]
ACTIVATION = (
    "state = 'unack' AND previous IN "
    "('normal', 'rtn_unack', 'shelved', 'suppressed', 'out_of_service')"
)
"""An activation, written out here apart from the code's (docs/alarms.md)."""


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "boiler_twin", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        env=env,
    )


class Page(HTMLParser):
    """Every element's tag and attributes, and the text of the page."""

    def __init__(self) -> None:
        super().__init__()
        self.elements: list[tuple[str, dict[str, str]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.elements.append((tag, {k: v or "" for k, v in attrs}))

    def handle_data(self, data: str) -> None:
        self.text.append(data)

    def having(self, attr: str, tag: str | None = None) -> list[dict[str, str]]:
        return [a for t, a in self.elements if attr in a and (tag is None or t == tag)]


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One real demo: 2 boilers for 120 s of sensor time, a steam leak on b2 at 60 s."""
    out = tmp_path_factory.mktemp("report")
    rrd = out / "demo" / "twin.rrd"
    args = ("--boilers", "2", "--duration", "120", "--speed", "20", "--rrd", str(rrd), "--no-api")
    with BoilerTwin("demo", *args) as run:
        assert run.wait(180.0) == 0, run.output()
    return rrd.parent


@pytest.fixture(scope="module")
def report(demo: Path) -> tuple[Path, Page]:
    html = demo / "report.html"
    res = run_cli("report", str(demo / "store"), "--out", str(html))
    assert res.returncode == 0, res.stderr
    assert str(html) in res.stdout
    page = Page()
    page.feed(html.read_text(encoding="utf-8"))
    return html, page


def test_the_leak_is_an_episode_with_its_onset_its_diagnosis_and_its_causal_chain(
    demo: Path, report: tuple[Path, Page]
) -> None:
    _, page = report
    store = VoyageStore(demo / "store")
    truth = store.query(
        "SELECT fault_id, start_s FROM faults WHERE boiler = 'b2' AND active ORDER BY t_s"
    ).to_pylist()[0]
    leak = store.query(
        f"SELECT min(t_s) AS t FROM alarms WHERE boiler = 'b2' AND alarm = 'STEAM_LEAK' "
        f"AND {ACTIVATION}"
    ).to_pylist()[0]["t"]
    assert leak is not None and leak > truth["start_s"]
    (row,) = page.having("data-fault", "tr")
    assert row["data-fault"] == truth["fault_id"] and row["data-kind"] == "steam_leak"
    assert float(row["data-onset"]) == truth["start_s"] == 60.0
    assert row["data-diagnosis"] == "STEAM_LEAK"
    assert float(row["data-diagnosis-t"]) == leak
    assert float(row["data-delay"]) == pytest.approx(leak - truth["start_s"])
    # the chains are the structure's: steam draw up, pressure and level down
    chains = [a["data-chain"].split() for a in page.having("data-chain")]
    assert ["mu_p", "dphi_k_dt", "phi_k", "mu_g"] in chains
    assert ["mu_p", "dphi_y_dt", "phi_y", "mu_v"] in chains
    st = derive(get_model("seed"), governors=True)
    for chain in chains:
        assert all(st.link(a, b) is not None for a, b in pairwise(chain))
    # the leak's alarm opens b2's first episode, its first-out; b1 has no alarm
    (first,) = [a for a in page.having("data-first-out", "tr") if a["data-first-out"] == "1"]
    assert (first["data-alarm"], float(first["data-t"]), first["data-episode"]) == (
        "STEAM_LEAK",
        leak,
        "1",
    )
    (diagnosed,) = page.having("data-episode", "li")
    assert diagnosed["data-alarm"] == "STEAM_LEAK"
    # the twin marked the same first-out in its journal as it ran
    with sqlite3.connect(demo / "journal.sqlite") as db:
        marked = db.execute(
            f"SELECT alarm, t_s FROM transitions WHERE first_out = 1 AND {ACTIVATION}"
        ).fetchall()
    assert marked == [("STEAM_LEAK", leak)]


def test_the_header_names_the_run_the_recording_and_the_times(
    demo: Path, report: tuple[Path, Page]
) -> None:
    _, page = report
    store = VoyageStore(demo / "store")
    runs = store.query("SELECT DISTINCT run FROM runs").column("run").to_pylist()
    fields = {a["data-field"] for a in page.having("data-field")}
    assert {"vessel", "boilers", "run", "model", "software version", "sensor time"} <= fields
    text = " ".join(page.text)
    assert runs[0] in text and "aurora" in text and "b1, b2" in text
    (link,) = page.having("data-recording")
    assert link["data-recording"] == str(demo / "twin.rrd")
    assert f"rerun {demo / 'twin.rrd'}" in text
    assert "twin (on " in text and "sensors (on " in text


def test_the_eemua_figures_are_the_store_s(demo: Path, report: tuple[Path, Page]) -> None:
    _, page = report
    store = VoyageStore(demo / "store")
    n = store.query(f"SELECT count(*) AS n FROM alarms WHERE {ACTIVATION}").to_pylist()[0]["n"]
    span = store.query(
        "SELECT min(t_s) AS t0, max(t_s) AS t1 FROM (SELECT t_s FROM states "
        "UNION ALL SELECT t_s FROM alarms)"
    ).to_pylist()[0]
    standing = store.query(
        "SELECT count(*) AS n FROM (SELECT boiler, alarm, arg_max(state, wall_s) AS last "
        "FROM alarms GROUP BY ALL) WHERE last IN ('unack', 'acked')"
    ).to_pylist()[0]["n"]
    run = {
        a["data-figure"]: float(a["data-value"])
        for t, a in page.elements
        if "data-figure" in a and t == "tr"
    }
    assert n >= 1 and run["activations"] == n
    assert run["alarms per 10 min, mean over the span"] == pytest.approx(
        n * 600.0 / (span["t1"] - span["t0"])
    )
    assert run["10-min intervals"] == 1 and run["peak in a fixed 10-min interval"] == n
    assert run["intervals in flood (> 10)"] == (100.0 if n > 10 else 0.0)
    assert run["standing at the end"] == standing
    tops = {a["data-top"]: int(a["data-count"]) for a in page.having("data-top")}
    assert tops["aurora/b2/STEAM_LEAK"] >= 1


def test_the_page_is_self_contained(report: tuple[Path, Page]) -> None:
    html, page = report
    tags = {t for t, _ in page.elements}
    assert not tags & {"script", "link", "img", "iframe", "object"}
    for _, attrs in page.elements:
        for k in ("src", "href", "xlink:href"):
            value = attrs.get(k, "")
            assert not value.startswith(("http:", "https:", "//")), (k, value)
    text = html.read_text(encoding="utf-8")
    assert "@import" not in text and "url(http" not in text
    assert len(page.having("data-plot", "figure")) == 2 and "<svg" in text


def test_the_report_looks_like_something_in_chromium(
    report: tuple[Path, Page], tmp_path: Path
) -> None:
    html, _ = report
    shot = tmp_path / "shot.png"
    res = subprocess.run(
        [
            "/usr/bin/chromium",
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--proxy-server=127.0.0.1:9",
            "--window-size=1200,1800",
            f"--screenshot={shot}",
            html.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert res.returncode == 0 and shot.exists(), res.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB")).astype(np.int64)
    ink = (img.sum(axis=2) < 600).mean()  # not near-white
    colours = len(np.unique(img.reshape(-1, 3) // 16, axis=0))
    assert ink > 0.02 and colours > 50, (ink, colours)
    # the plots drew: a blue estimate line somewhere in the page's lower part
    blue = (img[..., 2] > 150) & (img[..., 0] < 80) & (img[..., 1] < 160)
    assert blue[600:].sum() > 500


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda p: p / "nothing", "no such directory"),
        (lambda p: (p / "f.txt").write_text("x") and p / "f.txt", "not a voyage store"),
        (lambda p: (p / "empty").mkdir() or p / "empty", "not a voyage store"),
        (lambda p: (p / "young" / "runs").mkdir(parents=True) or p / "young", "holds no run"),
    ],
)
def test_a_bad_source_is_one_line_and_status_2(make, needle: str, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    res = run_cli("report", str(make(tmp_path)), "--out", str(tmp_path / "r.html"))
    _one_error_line(res, needle)
    assert not (tmp_path / "r.html").exists()


def test_an_unknown_run_or_boiler_is_one_line_and_status_2(demo: Path, tmp_path: Path) -> None:
    out = str(tmp_path / "r.html")
    store = str(demo / "store")
    _one_error_line(run_cli("report", store, "--out", out, "--run", "nope"), "--run: no run 'nope'")
    _one_error_line(run_cli("report", store, "--out", out, "--boiler", "b9"), "--boiler: no boiler")
    _one_error_line(run_cli("report", store, "--out", out, "--vessel", "x"), "--vessel: no vessel")
    ok = run_cli("report", store, "--out", out, "--boiler", "b2")
    assert ok.returncode == 0 and "1 boilers" in ok.stdout, ok.stderr


def _one_error_line(res: subprocess.CompletedProcess[str], needle: str) -> None:
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("boiler-twin"), res.stderr
    assert needle in lines[0] and "Traceback" not in res.stderr


# -- the pure parts, on hand-made transitions ------------------------------------------


def up(t: float, alarm: str, priority: str = "high", boiler: str = "b1") -> Change:
    return Change(t, boiler, alarm, "unack", "normal", priority)


def test_an_episode_opens_after_a_quiet_window_and_its_first_out_is_the_first() -> None:
    eps = episodes(
        [up(0, "A"), up(30, "B"), up(60, "C"), up(90.5, "D"), up(10, "X", boiler="b2")],
        window_s=30.0,
    )
    # 30 s apart is within the window (the lifecycle opens only beyond it)
    assert [(e.boiler, e.number, [r.alarm for r in e.raised]) for e in eps] == [
        ("b1", 1, ["A", "B", "C"]),
        ("b1", 2, ["D"]),
        ("b2", 1, ["X"]),
    ]
    assert eps[0].first_out.alarm == "A" and eps[0].end_s == 60.0


def test_a_tie_goes_to_the_highest_priority_then_to_the_alarm_set_s_order() -> None:
    tie = [up(5, "LOW", "low"), up(5, "CRIT", "critical"), up(5, "HIGH", "high")]
    assert episodes(tie, 30.0)[0].first_out.alarm == "CRIT"
    same = [up(5, "B"), up(5, "A"), up(5, "C")]
    assert episodes(same, 30.0, order=("C", "A", "B"))[0].first_out.alarm == "C"
    # tags the order does not know come after those it knows, and among equals the
    # first given stays first
    assert episodes(same, 30.0, order=("C",))[0].raised[1].alarm == "B"
    assert episodes(same, 30.0)[0].first_out.alarm == "B"


def test_only_activations_make_episodes_and_figures() -> None:
    changes = [
        up(0, "A"),
        Change(5, "b1", "A", "acked", "unack", "high"),
        Change(9, "b1", "A", "normal", "acked", "high"),
        Change(100, "b1", "A", "rtn_unack", "unack", "high"),  # not from normal: none
        Change(200, "b1", "A", "unack", "rtn_unack", "high"),  # active again: one
        Change(300, "b1", "B", "unack", "shelved", "low"),  # unshelved active: one
    ]
    assert [e.start_s for e in episodes(changes, 30.0)] == [0.0, 200.0, 300.0]
    f = figures(changes, 0.0, 600.0, source_by_boiler=False)
    assert f.performance.activations == 3
    assert [(s.alarm, s.state, s.raised_s) for s in f.standing] == [
        ("A", "unack", 200.0),
        ("B", "unack", 300.0),
    ]


def test_flood_intervals_count_more_than_ten_in_a_fixed_ten_minutes() -> None:
    t = [1.0 + i for i in range(11)] + [700.0 + i for i in range(10)]
    iv = intervals(t, 0.0, 1800.0)
    assert iv.counts == (11, 10, 0) and iv.flooded == 1
    assert iv.flood_share == pytest.approx(1 / 3) and iv.peak == 11
    assert iv.mean == pytest.approx(7.0)
    # a tail under a tenth of an interval folds into the one before
    assert intervals([605.0], 0.0, 650.0).counts == (1,)
    assert intervals([605.0], 0.0, 700.0).counts == (0, 1)
    assert intervals([], 5.0, 5.0).counts == (0,)


def test_chattering_is_three_raises_within_sixty_seconds() -> None:
    def raised(times: list[float]) -> list[Change]:
        out = []
        for t in times:
            out += [up(t, "C"), Change(t + 1, "b1", "C", "rtn_unack", "unack", "high")]
        return out

    f = figures(raised([0, 20, 59]), 0.0, 600.0, source_by_boiler=False)
    assert f.performance.chattering == (("C", 3),)
    f = figures(raised([0, 30, 60]), 0.0, 600.0, source_by_boiler=False)
    assert f.performance.chattering == ()  # [t, t + 60) holds two
    # cleared but unacknowledged at the end: not standing, not back to normal either
    assert f.standing == () and [s.state for s in last_states(raised([0]))] == ["rtn_unack"]


def test_hidden_alarms_are_not_standing() -> None:
    changes = [up(0, "A"), Change(10, "b1", "A", "shelved", "unack", "high")]
    f = figures(changes, 0.0, 60.0)
    assert f.standing == () and [(s.boiler, s.alarm) for s in f.hidden] == [("b1", "A")]


def test_an_alarm_names_a_fault_when_they_blame_the_same_cause() -> None:
    aset = builtin_alarm_set("seed")
    causes = {d.tag: explain.alarm_cause("seed", d) for d in aset.defs}
    leak = explain.fault_cause("seed", "steam_leak", None, 0.08)
    assert causes["STEAM_LEAK"] == leak and causes["PAL"] is None
    assert causes["FEED_LOSS"] == explain.fault_cause("seed", "feed_pump", "feed", 0.5)
    assert causes["LT_A_BIAS"] == explain.fault_cause("seed", "bias", "level_a", 40.0)
    assert causes["FUEL_VALVE_STUCK"] == explain.fault_cause("seed", "actuator_stuck", "fuel")
    assert not causes["FUEL_LOSS"].names(explain.fault_cause("seed", "actuator_stuck", "fuel"))  # type: ignore[union-attr]
    d = explain.diagnosis(
        leak, 60.0, [(50.0, "STEAM_LEAK"), (70.0, "PAL"), (84.0, "STEAM_LEAK")], causes
    )
    assert d.first == (70.0, "PAL") and d.naming == (84.0, "STEAM_LEAK") and d.delay_s == 24.0
    none = explain.diagnosis(leak, 60.0, [(70.0, "PAL")], causes)
    assert none.naming is None and math.isnan(none.delay_s)
    with pytest.raises(ValueError, match="target"):
        explain.fault_cause("seed", "bias", "nowhere")


def test_the_chains_follow_the_structure_s_signs() -> None:
    for model in ("seed", "bell_astrom"):
        st = derive(get_model(model), governors=True)
        feed = explain.fault_cause(model, "feed_pump", "feed", 1.0)
        chains = explain.chains(st, feed)
        assert chains and all(c[0].node == feed.node and c[0].direction == -1 for c in chains)
        for c in chains:
            for a, b in pairwise(c):
                link = st.link(a.node, b.node)
                assert link is not None and b.sign == link.sign
                assert b.direction == a.direction * link.sign
        # a misread level: the governor that regulates the level answers the reading
        level = explain.fault_cause(model, "bias", "level_a", 40.0)
        (chain,) = explain.chains(st, level)
        assert (
            chain[0].node == level.node and st.link(chain[0].node, chain[1].node).via == "governor"
        )  # type: ignore[union-attr]
