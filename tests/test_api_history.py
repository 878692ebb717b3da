"""History out of the voyage store, over a real API process and a store written by the
store's own writer (StoreWriter, as the twin writes it): ranges of sensor and wall-clock
time, raw and aggregated rows checked against numpy on the same data, cursor pages that
add up to the whole, CSV and Parquet downloads, and the problems (no store, no rows,
rules broken) as problem+json."""

from __future__ import annotations

import base64
import io
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest

from services.store import RunInfo, StoreWriter
from tests.test_api_support import ApiServer, free_port

DAY = 1_798_761_600.0  # 2027-01-01T00:00:00Z
RUN = "20270101T000000Z-abc123"
N = 7200  # 2 h of states at 1 Hz
BASE = "/v1/vessels/aurora/boilers/b1/history"


def write_store(root: Path) -> dict[str, np.ndarray]:
    """Two hours of boiler aurora/b1 (states at 1 Hz, two signals' samples at 2 Hz, a
    forecast every 60 s, three alarm transitions), the second hour on the next wall day."""
    w = StoreWriter(root, RunInfo(RUN, "twin", model="seed"), background=False)
    part = w.partition("aurora", "b1")
    t = np.arange(N, dtype=float)
    wall = DAY - 3600 + t  # the first hour on 2026-12-31, the second on 2027-01-01
    pressure = 15 + np.sin(t / 300)
    states = {"wall_s": wall, "t_s": t, "model": ["seed"] * N, "status": ["ok"] * N}
    states |= {"drum_pressure": pressure, "drum_pressure_std": np.full(N, 0.01)}
    states |= {"drum_level": np.cos(t / 100), "drum_level_std": np.full(N, 2.0)}
    w.append("states", part, states)
    ts = np.repeat(np.arange(2 * N) / 2.0, 2)
    m = len(ts)
    w.append(
        "samples",
        part,
        {
            "arrival": np.arange(m),
            "batch": np.arange(m) // 2,
            "round": np.arange(m) // 2,
            "wall_s": DAY - 3600 + ts,
            "t_s": ts,
            "signal": ["drum_pressure", "level_a"] * (m // 2),
            "value": np.arange(m, dtype=float),
            "seq": np.arange(m),
            "source": ["gw"] * m,
            "epoch": np.ones(m, dtype=np.int64),
            "verdict": ["accepted"] * m,
        },
    )
    issued = np.arange(0, N, 60, dtype=float)
    k = len(issued)
    w.append(
        "forecasts",
        part,
        {
            "wall_s": DAY - 3600 + issued,
            "issued_t_s": issued,
            "signal": ["drum_pressure"] * k,
            "unit": ["bar(g)"] * k,
            "horizon_s": np.full(k, 120.0),
            "coverage": np.full(k, 0.9),
            "assumption": ["governors"] * k,
            "demand_std_1min_pct": np.full(k, 1.0),
            "governor_step_s": np.full(k, 1.0),
            "lead_s": [[0.0, 60.0, 120.0]] * k,
            "mean": [[15.0, 15.1, 15.2]] * k,
            "lower": [[14.9, 14.9, 14.9]] * k,
            "upper": [[15.1, 15.3, 15.5]] * k,
            "crossings": [None] * k,
        },
    )
    alarms = {
        "wall_s": DAY - 3600 + np.array([100.0, 200.0, 4000.0]),
        "t_s": np.array([100.0, 200.0, 4000.0]),
        "alarm": ["LAH", "LAH", "PAL"],
        "state": ["unack", "acked", "unack"],
        "previous": ["normal", "unack", "normal"],
        "priority": ["high", "high", "medium"],
        "message": ["high level", "high level", "low pressure"],
        "value": np.array([210.0, 205.0, 9.0]),
        "limit": np.array([200.0, 200.0, 10.0]),
        "user": [None, "c.engineer", None],
        "comment": [None, "checked", None],
    }
    w.append("alarms", part, alarms)
    w.close()
    return {"t": t, "pressure": pressure}


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    root = tmp_path_factory.mktemp("store")
    return root, write_store(root)


@pytest.fixture(scope="module")
def api(store: tuple[Path, dict[str, np.ndarray]]) -> Iterator[httpx.Client]:
    listen = f"tcp/127.0.0.1:{free_port()}"
    with ApiServer("--listen", listen, "--store", str(store[0]), max_history_rows=5000) as s:
        yield s.client


def test_a_day_per_minute_matches_numpy(
    api: httpx.Client, store: tuple[Path, dict[str, np.ndarray]]
) -> None:
    _, data = store
    for agg, fn in (("mean", np.mean), ("min", np.min), ("max", np.max), ("last", lambda x: x[-1])):
        r = api.get(f"{BASE}/states", params={"interval_s": 60, "agg": agg, "limit": 500})
        assert r.status_code == 200, r.text
        page = r.json()
        assert page["rows"] == 120 and page["next_cursor"] is None
        assert page["resolution"] == "60s" and page["agg"] == agg
        expect = [fn(data["pressure"][i : i + 60]) for i in range(0, N, 60)]
        assert np.allclose(page["data"]["drum_pressure"], expect, rtol=0, atol=1e-12), agg
        assert page["data"]["rows"] == [60] * 120
        assert page["data"]["t_s"][:2] == [0.0, 60.0] and set(page["data"]["run"]) == {RUN}
    # 90 s is no whole number of minutes: aggregated from the rows, not the minute rollups
    odd = api.get(f"{BASE}/states", params={"interval_s": 90, "agg": "max", "limit": 500}).json()
    expect = [np.max(data["pressure"][i : i + 90]) for i in range(0, N, 90)]
    assert np.allclose(odd["data"]["drum_pressure"], expect, rtol=0, atol=1e-12)
    assert odd["columns"] == page["columns"]  # the same columns either way
    some = api.get(f"{BASE}/states", params={"interval_s": 600, "columns": "drum_level"}).json()
    assert "drum_pressure" not in some["columns"] and "drum_level" in some["columns"]


def test_ranges_of_sensor_and_wall_time(api: httpx.Client) -> None:
    r = api.get(f"{BASE}/states", params={"since_s": 10, "until_s": 20}).json()
    assert r["data"]["t_s"] == [float(x) for x in range(10, 20)]
    since = datetime.fromtimestamp(DAY, UTC).isoformat()  # the second hour: the next day
    r = api.get(f"{BASE}/states", params={"since": since, "limit": 5000, "interval_s": 3600})
    assert r.status_code == 200, r.text
    assert r.json()["data"]["t_s"] == [3600.0] and r.json()["data"]["rows"] == [3600]
    until = "2027-01-01T00:00:10+00:00"
    r = api.get(f"{BASE}/alarms", params={"since": "2026-12-31T23:00:00Z", "until": until})
    assert [
        (a, s) for a, s in zip(r.json()["data"]["alarm"], r.json()["data"]["state"], strict=True)
    ] == [
        ("LAH", "unack"),
        ("LAH", "acked"),
    ]


def test_cursor_pages_add_up_to_the_whole(api: httpx.Client) -> None:
    seen: list[float] = []
    url: str | None = f"{BASE}/samples?signal=level_a&limit=4000"
    pages = 0
    while url is not None:
        r = api.get(url)
        assert r.status_code == 200, r.text
        seen += r.json()["data"]["t_s"]
        url = r.json()["next"]
        assert (url is None) == ("link" not in r.headers)
        pages += 1
    assert pages == 4 and seen == list(np.arange(2 * N) / 2.0)
    bad = api.get(f"{BASE}/samples", params={"cursor": "not-a-cursor"})
    assert bad.status_code == 422 and bad.json()["field"] == "query.cursor"
    other = base64.urlsafe_b64encode(b'["x", 1]').decode()
    bad = api.get(f"{BASE}/states", params={"cursor": other})
    assert bad.status_code == 422 and bad.json()["field"] == "query.cursor", bad.text


def test_csv_and_parquet_downloads(api: httpx.Client) -> None:
    r = api.get(f"{BASE}/forecasts", params={"format": "csv", "limit": 3})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    lines = r.text.splitlines()
    assert lines[0].startswith('"run","wall_s","issued_t_s"') and len(lines) == 4
    assert '"[0.0,60.0,120.0]"' in lines[1]
    r = api.get(f"{BASE}/states", headers={"Accept": "application/vnd.apache.parquet"})
    assert r.headers["content-type"] == "application/vnd.apache.parquet"
    table = pq.read_table(io.BytesIO(r.content))
    assert table.num_rows == 1000 and "drum_pressure_std" in table.column_names
    assert 'rel="next"' in r.headers["link"]
    thin = api.get(f"{BASE}/forecasts", params={"interval_s": 600, "agg": "last"}).json()
    assert thin["data"]["issued_t_s"][:2] == [540.0, 1140.0]


@pytest.mark.parametrize(
    ("path", "params", "status", "error", "field"),
    [
        ("/v1/vessels/aurora/boilers/b9/history/states", {}, 404, "no_history", "path.boiler"),
        (f"{BASE}/states", {"since_s": 5, "until_s": 1}, 422, "validation_error", "query.until_s"),
        (f"{BASE}/states", {"agg": "max"}, 422, "validation_error", "query.agg"),
        (f"{BASE}/alarms", {"interval_s": 60}, 422, "validation_error", "query.interval_s"),
        (
            f"{BASE}/forecasts",
            {"interval_s": 60, "agg": "mean"},
            422,
            "validation_error",
            "query.agg",
        ),
        (f"{BASE}/states", {"columns": "nope"}, 422, "validation_error", "query.columns"),
        (f"{BASE}/alarms", {"signal": "x"}, 422, "validation_error", "query.signal"),
        (f"{BASE}/states", {"limit": 5001}, 422, "limit_exceeded", "query.limit"),
        (f"{BASE}/nope", {}, 422, "validation_error", "path.kind"),
    ],
)
def test_problems_name_their_field(
    api: httpx.Client, path: str, params: dict[str, object], status: int, error: str, field: str
) -> None:
    r = api.get(path, params=params)
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert (r.json()["error"], r.json()["field"]) == (error, field), r.text


def test_without_a_store_history_is_unavailable() -> None:
    with ApiServer("--listen", f"tcp/127.0.0.1:{free_port()}") as s:
        r = s.client.get(f"{BASE}/states")
        assert r.status_code == 503 and r.json()["error"] == "store_unavailable", r.text
        assert "--store" in r.json()["message"]
        doc = s.client.get("/openapi.json").json()
    op = doc["paths"]["/v1/vessels/{vessel}/boilers/{boiler}/history/{kind}"]["get"]
    assert op["operationId"] == "getBoilerHistory"
    assert {"200", "404", "422", "503"} <= set(op["responses"])
    assert set(op["responses"]["200"]["content"]) == {
        "application/json",
        "text/csv",
        "application/vnd.apache.parquet",
    }
    assert "since_s at most until_s, since at most until" in op["x-rules"]
