"""Voyage profiles: seeded determinism, every kind of leg, loads within their plan."""

from __future__ import annotations

import numpy as np
import pytest

from twin_core.plant.voyage import PLAN, generate_voyage, steam_input, steam_schedule


def voyage(seed: int, duration_s: float = 4 * 3600.0, scale: float = 0.05):  # type: ignore[no-untyped-def]
    return generate_voyage(np.random.default_rng(seed), duration_s, scale=scale)


def test_the_same_seed_gives_the_same_voyage_and_another_seed_another() -> None:
    a, b, c = voyage(7), voyage(7), voyage(8)
    np.testing.assert_array_equal(a.times_s, b.times_s)
    np.testing.assert_array_equal(a.load, b.load)
    assert a.legs == b.legs
    assert not (len(a.times_s) == len(c.times_s) and np.array_equal(a.load, c.load))


def test_a_voyage_has_every_kind_of_leg_in_order_and_fills_its_duration() -> None:
    v = voyage(1)
    kinds = [leg.kind for leg in v.legs]
    assert set(kinds) == {"port", "manoeuvring", "sea", "load_change"}
    assert kinds[:3] == ["port", "manoeuvring", "sea"]
    assert v.legs[0].start_s == 0.0 and v.legs[-1].end_s == pytest.approx(4 * 3600.0)
    for prev, nxt in zip(v.legs, v.legs[1:], strict=False):
        assert prev.end_s == nxt.start_s
    assert (np.diff(v.times_s) > 0).all()


def test_loads_follow_each_legs_plan() -> None:
    v = voyage(2, scale=0.02)
    t = np.arange(0.0, 4 * 3600.0, 1.0)
    load = v.at(t)
    assert ((load >= 0.08) & (load <= 0.75)).all()
    for kind in ("port", "sea"):
        lo, hi = PLAN[kind].load
        for leg in v.legs:
            if leg.kind != kind:
                continue
            # away from the ramp in from the leg before
            inside = (t >= leg.start_s + 0.5 * (leg.end_s - leg.start_s)) & (t < leg.end_s)
            assert ((load[inside] >= lo - 1e-9) & (load[inside] <= hi + 1e-9)).all(), kind
    port = [leg for leg in v.legs if leg.kind == "port"]
    sea = [leg for leg in v.legs if leg.kind == "sea"]
    assert max(v.at(np.array([leg.end_s - 1.0]))[0] for leg in port) < min(
        v.at(np.array([leg.end_s - 1.0]))[0] for leg in sea
    )


def test_manoeuvring_changes_the_load_far_more_often_than_the_sea_passage() -> None:
    v = voyage(3, duration_s=24 * 3600.0, scale=1.0)

    def changes_per_hour(kind: str) -> float:
        total = sum(leg.end_s - leg.start_s for leg in v.legs if leg.kind == kind)
        n = sum(
            int(((v.times_s >= leg.start_s) & (v.times_s < leg.end_s)).sum())
            for leg in v.legs
            if leg.kind == kind
        )
        return n / (total / 3600.0)

    assert changes_per_hour("manoeuvring") > 20 * changes_per_hour("sea")


def test_the_steam_schedule_is_a_table_of_the_models_steam_input() -> None:
    v = voyage(4)
    seed = steam_schedule(v, "seed")
    assert seed.kind == "table" and seed.interpolation == "linear"
    assert seed.values == pytest.approx(v.load.tolist())
    ba = steam_schedule(v, "bell_astrom")
    assert steam_input("bell_astrom", np.array([1.0]))[0] == pytest.approx(0.69)
    assert min(ba.values) > 0.19 / 1.1 and max(ba.values) < 0.69
    with pytest.raises(ValueError, match="steam input"):
        steam_input("steam_engine", np.array([1.0]))
    with pytest.raises(ValueError, match="duration_s"):
        generate_voyage(np.random.default_rng(0), 0.0)
