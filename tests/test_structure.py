"""The causal structure is derived from the term table, with the signs of model.md."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dashboards.structure_diagram import draw
from twin_core.model.models import BELL_ASTROM, SEED, Model
from twin_core.model.scenario import builtin, parse_scenario
from twin_core.model.structure import (
    Link,
    Loop,
    Structure,
    derive,
    derive_for_scenario,
    governors_of,
)
from twin_core.model.terms import Equation, ModelDef, Term, descriptor, evaluate_rates, rate_name

# Every link of the seed model, read off equations (1) and (2) of model.md:
#   Ta1 · dφK/dt = μG + a1·μV − a2·μP − a3·dμP/dt − k·φK
#   Ta2 · dφY/dt = μV − b1·φK − b2·dφK/dt − b3·μP − b4·dμP/dt
SEED_LINKS = {
    ("mu_g", "dphi_k_dt", +1),
    ("a1", "dphi_k_dt", +1),
    ("mu_v", "dphi_k_dt", +1),
    ("a2", "dphi_k_dt", -1),
    ("mu_p", "dphi_k_dt", -1),
    ("a3", "dphi_k_dt", -1),
    ("dmu_p_dt", "dphi_k_dt", -1),
    ("k", "dphi_k_dt", -1),
    ("phi_k", "dphi_k_dt", -1),
    ("ta1", "dphi_k_dt", -1),
    ("mu_v", "dphi_y_dt", +1),
    ("b1", "dphi_y_dt", -1),
    ("phi_k", "dphi_y_dt", -1),
    ("b2", "dphi_y_dt", -1),
    ("dphi_k_dt", "dphi_y_dt", -1),
    ("b3", "dphi_y_dt", -1),
    ("mu_p", "dphi_y_dt", -1),
    ("b4", "dphi_y_dt", -1),
    ("dmu_p_dt", "dphi_y_dt", -1),
    ("ta2", "dphi_y_dt", -1),
    ("dphi_k_dt", "phi_k", +1),
    ("dphi_y_dt", "phi_y", +1),
    ("mu_p", "dmu_p_dt", +1),
}


def triples(s: Structure) -> set[tuple[str, str, int]]:
    return {(ln.source, ln.target, ln.sign) for ln in s.links}


def loops(s: Structure) -> list[tuple[tuple[str, ...], int]]:
    return [(lp.nodes, lp.polarity) for lp in s.loops]


def with_equations(model: Model, *equations: Equation) -> Model:
    """The model with some of its equations replaced (matched by state)."""
    new = {eq.state: eq for eq in equations}
    d = model.definition
    definition = ModelDef(
        d.name, d.states, d.inputs, d.params, tuple(new.get(eq.state, eq) for eq in d.equations)
    )
    return dataclasses.replace(model, definition=definition)


def with_signs(model: Model, signs: dict[tuple[int, int], int]) -> Model:
    """The model with the signs of some terms (equation index, term index) replaced."""
    eqs = []
    for i, eq in enumerate(model.definition.equations):
        terms = tuple(Term(signs.get((i, j), t.sign), t.factors) for j, t in enumerate(eq.terms))
        eqs.append(dataclasses.replace(eq, terms=terms))
    return with_equations(model, *eqs)


# --- seed model ----------------------------------------------------------------------


def test_seed_plant_alone_has_one_balancing_loop_through_k() -> None:
    s = derive(SEED)
    assert loops(s) == [(("phi_k", "dphi_k_dt"), -1)]
    assert s.loops[0].kind == "balancing"


def test_the_level_equation_has_no_internal_loop() -> None:
    """φY is a pure integrator: nothing in the plant feeds φY back to its own rate."""
    s = derive(SEED)
    assert not any("phi_y" in lp.nodes or "dphi_y_dt" in lp.nodes for lp in s.loops)
    assert not any(ln.source == "phi_y" for ln in s.links)


def test_every_seed_link_has_the_sign_of_model_md_and_there_are_no_others() -> None:
    s = derive(SEED)
    assert triples(s) == SEED_LINKS
    assert len(s.links) == len(SEED_LINKS)  # one link per (cause, effect)


def test_seed_link_signs_agree_with_the_descriptor_matrices() -> None:
    """Two ways to the same signs: the structure and E·ẋ = A0·x + B0·u + B1·u̇ (nominal)."""
    s = derive(SEED)
    p = SEED.param_set().arrays(1)
    d = descriptor(SEED.definition, p, 1)
    for i, x in enumerate(SEED.states):
        rate = rate_name(x)
        for j, v in enumerate(SEED.states):
            ln = s.link(v, rate)
            assert (ln.sign if ln else 0) == np.sign(d.A0[0, i, j])
            if i != j:  # a rate on the right-hand side: E gains −coefficient
                ln = s.link(rate_name(v), rate)
                assert (ln.sign if ln else 0) == np.sign(-d.E[0, i, j])
        for j, u in enumerate(SEED.inputs):
            ln = s.link(u, rate)
            assert (ln.sign if ln else 0) == np.sign(d.B0[0, i, j])
            ln = s.link(rate_name(u), rate)
            assert (ln.sign if ln else 0) == np.sign(d.B1[0, i, j])


def test_seed_with_governors_has_three_balancing_and_two_reinforcing_loops() -> None:
    """By hand, from SEED_LINKS plus the governors φK → μG (−) and φY → μV (−):

    - φK → dφK/dt → φK: (−)(+) = − (self-regulation through k)
    - φK → μG → dφK/dt → φK: (−)(+)(+) = − (fuel governor)
    - φY → μV → dφY/dt → φY: (−)(+)(+) = − (feed governor)
    - φY → μV → dφK/dt → dφY/dt → φY: (−)(+ a1)(− b2)(+) = + (feed water raises the
      pressure's rate, whose swell term lowers the level's rate)
    - φK → dφY/dt → φY → μV → dφK/dt → φK: (− b1)(+)(−)(+ a1)(+) = + (the same through
      φK itself)

    No other elementary cycle: μG is reached only from φK, μP and dμP/dt from nothing.
    """
    s = derive(SEED, governors=True)
    assert dict(s.governors) == {"mu_g": "phi_k", "mu_v": "phi_y"}
    assert triples(s) == SEED_LINKS | {("phi_k", "mu_g", -1), ("phi_y", "mu_v", -1)}
    assert loops(s) == [
        (("phi_k", "dphi_k_dt"), -1),
        (("phi_k", "mu_g", "dphi_k_dt"), -1),
        (("phi_y", "mu_v", "dphi_y_dt"), -1),
        (("phi_y", "mu_v", "dphi_k_dt", "dphi_y_dt"), +1),
        (("phi_k", "dphi_y_dt", "phi_y", "mu_v", "dphi_k_dt"), +1),
    ]
    assert [lp.kind for lp in s.loops] == ["balancing"] * 3 + ["reinforcing"] * 2


def test_an_explicit_governor_mapping_closes_only_those_inputs() -> None:
    s = derive(SEED, {"mu_g": "phi_k"})
    assert loops(s) == [(("phi_k", "dphi_k_dt"), -1), (("phi_k", "mu_g", "dphi_k_dt"), -1)]
    assert derive(SEED, {}) == derive(SEED)


@pytest.mark.parametrize(
    ("mapping", "fault"),
    [({"mu_x": "phi_k"}, "governors.mu_x"), ({"mu_g": "nothing"}, "governors.mu_g")],
)
def test_a_bad_governor_mapping_names_the_input(mapping: dict[str, str], fault: str) -> None:
    with pytest.raises(ValueError, match=fault):
        derive(SEED, mapping)


def test_a_scenario_serves_the_structure_it_runs() -> None:
    paper = builtin("paper")
    assert governors_of(paper) == {"mu_g": "phi_k", "mu_v": "phi_y"}
    assert derive_for_scenario(paper) == derive(SEED, governors=True)
    doc = paper.model_dump(by_alias=True, exclude_none=True)
    doc["inputs"]["mu_v"] = {"kind": "constant", "value": 0.5}
    assert derive_for_scenario(parse_scenario(doc)) == derive(SEED, {"mu_g": "phi_k"})


# --- derived, not typed in -------------------------------------------------------------


def test_flipping_a_term_sign_flips_its_links_and_the_loop() -> None:
    """+k·φK instead of −k·φK: the link and the self-regulation loop turn positive."""
    flipped = with_signs(SEED, {(0, 4): +1})
    s = derive(flipped)
    assert s.link("phi_k", "dphi_k_dt") == Link("phi_k", "dphi_k_dt", +1)
    assert s.link("k", "dphi_k_dt") == Link("k", "dphi_k_dt", +1)
    assert loops(s) == [(("phi_k", "dphi_k_dt"), +1)]
    assert s.loops[0].kind == "reinforcing"
    assert triples(s) ^ SEED_LINKS == {
        ("phi_k", "dphi_k_dt", -1),
        ("phi_k", "dphi_k_dt", +1),
        ("k", "dphi_k_dt", -1),
        ("k", "dphi_k_dt", +1),
    }


def test_flipping_the_feed_term_flips_the_feed_governor_loop() -> None:
    s = derive(with_signs(SEED, {(1, 0): -1}), governors=True)
    assert s.link("mu_v", "dphi_y_dt") == Link("mu_v", "dphi_y_dt", -1)
    assert (("phi_y", "mu_v", "dphi_y_dt"), +1) in loops(s)


def test_a_new_term_appears_as_a_new_link_and_loop() -> None:
    """Give the level self-regulation, −b1·φY: a new balancing loop through φY."""
    eq = SEED.definition.equations[1]
    extra = dataclasses.replace(eq, terms=(*eq.terms, Term(-1, (("b1", 1.0), ("phi_y", 1.0)))))
    s = derive(with_equations(SEED, extra))
    assert s.link("phi_y", "dphi_y_dt") == Link("phi_y", "dphi_y_dt", -1)
    assert loops(s) == [(("phi_k", "dphi_k_dt"), -1), (("phi_y", "dphi_y_dt"), -1)]


def test_terms_of_both_signs_merge_by_the_partial_derivative() -> None:
    """Add −a2·μV to (1): a1·μV − a2·μV, ∂/∂μV = (a1 − a2)/Ta1 = (0.2 − 0.8)/30 < 0 at
    nominal, so one link μV → dφK/dt with sign −; with a2 = 0.1 it is +."""
    eq = SEED.definition.equations[0]
    extra = dataclasses.replace(eq, terms=(*eq.terms, Term(-1, (("a2", 1.0), ("mu_v", 1.0)))))
    model = with_equations(SEED, extra)
    s = derive(model)
    assert s.link("mu_v", "dphi_k_dt") == Link("mu_v", "dphi_k_dt", -1)
    assert s.link("mu_v", "dphi_k_dt").via == "operating_point"  # type: ignore[union-attr]
    assert sum(ln.source == "mu_v" and ln.target == "dphi_k_dt" for ln in s.links) == 1
    assert s.link("a2", "dphi_k_dt") == Link("a2", "dphi_k_dt", -1)  # equal signs merge
    light = derive(model, params={"a2": 0.1})
    assert light.link("mu_v", "dphi_k_dt") == Link("mu_v", "dphi_k_dt", +1)


def test_terms_that_cancel_exactly_keep_the_first_terms_sign() -> None:
    """−k·φK + k·φK: no sign at any point; the link keeps the first term's (−)."""
    eq = SEED.definition.equations[0]
    extra = dataclasses.replace(eq, terms=(*eq.terms, Term(+1, (("k", 1.0), ("phi_k", 1.0)))))
    s = derive(with_equations(SEED, extra))
    assert s.link("phi_k", "dphi_k_dt") == Link("phi_k", "dphi_k_dt", -1)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from([-1, 1]), min_size=10, max_size=10))
def test_every_link_takes_its_terms_sign(signs: list[int]) -> None:
    """Any signs in the seed table: each (non-parameter) link has its term's sign, and
    the pressure loop's polarity is the sign of the k·φK term."""
    table = {(i, j): signs[5 * i + j] for i in range(2) for j in range(5)}
    model = with_signs(SEED, table)
    s = derive(model)
    for i, eq in enumerate(model.definition.equations):
        for j, t in enumerate(eq.terms):
            for name, _ in t.factors:
                ln = s.link(name, rate_name(eq.state))
                assert ln is not None
                assert ln.sign == table[(i, j)]  # each factor is in one term per equation
    assert loops(s) == [(("phi_k", "dphi_k_dt"), table[(0, 4)])]


# --- Bell–Åström -----------------------------------------------------------------------


def test_bell_astrom_density_is_an_integrating_mode() -> None:
    """∂f3/∂x3 = 0: no link x3 → dx3_dt, so no self-loop on x3 (model.md §2)."""
    s = derive(BELL_ASTROM)
    assert s.link("x3", "dx3_dt") is None
    assert loops(s) == [(("x1", "dx1_dt"), -1), (("x2", "dx2_dt"), -1)]


def test_bell_astrom_mixed_terms_take_the_sign_at_the_operating_point() -> None:
    """x1 enters dx2/dt as +c_e·u2·x1^(9/8) and −e_0·x1^(9/8): ∂ = 9/8·x1^(1/8)·
    (c_e·u2 − e_0)/tau_e > 0 at u2 = 0.69; dx3/dt as −c_v·u2·x1 + r_0·x1: ∂ < 0."""
    s = derive(BELL_ASTROM)
    assert s.link("x1", "dx2_dt") == Link("x1", "dx2_dt", +1)
    assert s.link("x1", "dx3_dt") == Link("x1", "dx3_dt", -1)
    assert {ln.via for ln in s.links if ln.source == "x1" and ln.target != "y3"} == {
        "term",
        "operating_point",
    }
    # With a turbine offset above c_e·u2 the derivative, and the link, turn negative.
    heavy = derive(BELL_ASTROM, params={"e_0": 1.0})
    assert heavy.link("x1", "dx2_dt") == Link("x1", "dx2_dt", -1)


def test_bell_astrom_link_signs_agree_with_the_jacobian_at_the_operating_point() -> None:
    """Two ways to the same signs: the structure and central differences of the rhs."""
    s = derive(BELL_ASTROM)
    d = BELL_ASTROM.definition
    p = BELL_ASTROM.param_set().arrays(1)
    z0 = np.array([*BELL_ASTROM.default_initial.values(), *BELL_ASTROM.operating_u.values()])
    names = (*d.states, *d.inputs)
    for j, v in enumerate(names):
        h = 1e-6 * max(1.0, abs(z0[j]))
        zp, zm = z0.copy(), z0.copy()
        zp[j] += h
        zm[j] -= h
        z = np.stack([zp, zm])
        f = evaluate_rates(d, z[:, :3], z[:, 3:], p)
        jac = (f[0] - f[1]) / (2 * h)
        for i, x in enumerate(d.states):
            ln = s.link(v, rate_name(x))
            expected = 0 if abs(jac[i]) < 1e-12 else int(np.sign(jac[i]))
            assert (ln.sign if ln else 0) == expected, (v, x)


def test_bell_astrom_level_output_shows_swell_and_shrink() -> None:
    """Opening the steam valve raises the level at once (swell); more feed water makes
    it dip (shrink); the electric output x2 does not enter y3."""
    s = derive(BELL_ASTROM)
    assert s.link("u2", "y3") == Link("u2", "y3", +1)
    assert s.link("u3", "y3") == Link("u3", "y3", -1)
    assert s.link("x2", "y3") is None
    assert s.nodes["y3"] == "output"


def test_bell_astrom_governors_close_loops_through_the_level() -> None:
    s = derive(BELL_ASTROM, governors=True)
    assert dict(s.governors) == {"u1": "x1", "u2": "x2", "u3": "y3"}
    found = loops(s)
    assert (("x1", "u1", "dx1_dt"), -1) in found
    assert (("x2", "u2", "dx2_dt"), -1) in found
    # the feed governor on the level: x3 → y3 → u3 → dx3/dt → x3 is balancing
    assert (("x3", "y3", "u3", "dx3_dt"), -1) in found
    # direct feed-through u3 → y3 (shrink) against the governor: reinforcing
    assert (("u3", "y3"), +1) in found


# --- shape and determinism -------------------------------------------------------------


@pytest.mark.parametrize("model", [SEED, BELL_ASTROM], ids=lambda m: m.name)
@pytest.mark.parametrize("governors", [False, True])
def test_loops_are_elementary_signed_and_deterministic(model: Model, governors: bool) -> None:
    s = derive(model, governors)
    assert s == derive(model, governors)
    sign = {(ln.source, ln.target): ln.sign for ln in s.links}
    for lp in s.loops:
        assert len(set(lp.nodes)) == len(lp.nodes)
        pairs = list(zip(lp.nodes, (*lp.nodes[1:], lp.nodes[0]), strict=True))
        assert lp.polarity == int(np.prod([sign[p] for p in pairs]))
        states_in = [n for n in model.states if n in lp.nodes]
        assert lp.nodes[0] == (states_in[0] if states_in else min(lp.nodes))
    keys = [(len(lp.nodes), lp.nodes) for lp in s.loops]
    assert keys == sorted(keys)
    assert len({(ln.source, ln.target) for ln in s.links}) == len(s.links)
    assert {ln.source for ln in s.links} | {ln.target for ln in s.links} <= set(s.nodes)


def test_json_has_the_contract_shape() -> None:
    doc = derive(SEED, governors=True).to_json()
    assert json.loads(json.dumps(doc)) == doc
    assert {"links", "loops"} <= set(doc)
    assert all(set(ln) == {"from", "to", "sign"} for ln in doc["links"])
    assert all(ln["sign"] in ("+", "-") for ln in doc["links"])
    assert all(set(lp) == {"nodes", "polarity"} for lp in doc["loops"])
    assert {"from": "mu_g", "to": "dphi_k_dt", "sign": "+"} in doc["links"]
    assert doc["loops"][0] == {"nodes": ["phi_k", "dphi_k_dt"], "polarity": "-"}
    assert doc["model"] == "seed"
    assert doc["governors"] == {"mu_g": "phi_k", "mu_v": "phi_y"}
    kinds = {n["name"]: n["kind"] for n in doc["nodes"]}
    assert kinds["phi_k"] == "state"
    assert kinds["dphi_k_dt"] == "rate"
    assert kinds["mu_p"] == "input"
    assert kinds["dmu_p_dt"] == "input_rate"
    assert kinds["ta1"] == "parameter"


def test_text_lists_links_then_loops() -> None:
    text = derive(SEED).to_text()
    lines = text.splitlines()
    assert "  mu_g --(+)--> dphi_k_dt" in lines
    assert "  phi_k --(-)--> dphi_k_dt" in lines
    assert "  (-) balancing: phi_k -> dphi_k_dt -> phi_k" in lines
    assert text.index("links (23)") < text.index("loops (1)")
    assert "reinforcing" in derive(SEED, governors=True).to_text()


def test_loop_and_link_reject_bad_signs() -> None:
    with pytest.raises(ValueError, match="sign"):
        Link("a", "b", 0)
    assert Loop(("a", "b"), -1).to_text() == "(-) balancing: a -> b -> a"


def test_the_core_structure_module_does_not_load_matplotlib() -> None:
    code = "import sys, twin_core.model.structure; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# --- diagram ---------------------------------------------------------------------------


@pytest.mark.parametrize("model", [SEED, BELL_ASTROM], ids=lambda m: m.name)
def test_the_diagram_is_a_valid_png(model: Model, tmp_path: Path) -> None:
    path = draw(derive(model, governors=True), tmp_path / "structure.png")
    data = path.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    assert len(data) > 10_000


def test_the_diagram_is_a_valid_svg(tmp_path: Path) -> None:
    path = draw(derive(SEED), tmp_path / "sub" / "structure.svg")
    root = ET.parse(path).getroot()
    assert root.tag.endswith("svg")
    assert "dphi_k_dt" in path.read_text()


def test_the_diagram_refuses_other_formats(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"\.svg or \.png"):
        draw(derive(SEED), tmp_path / "structure.pdf")
