"""Matched comparison paths (wlctl.planning.comparison) for a hand-made plan built without the NLP.

The plan: from settings.x0, u_l = −0.01 m/s² throughout (v_b 0.10 → 0.05 m/s) and a curl pulse
u_r = 0.3 rad/s² for 1 s from t_c; t_c is found by bisection so that the tip ends on the pile
surface at t_f.  It satisfies every plan check of trajectory.violations (bounds, dynamics, exit,
payload ≥ m_min) and is a drive-then-curl dig like the paper's optimal path.
"""

import json
import math

import numpy as np
import pytest

from wlctl.planning.profile import Profile
from wlctl import config
from wlctl.planning import comparison as C
from wlctl.planning import energy, settings, trajectory
from wlctl.planning.variables import PlanInput, PlanState
from wlctl.soil import geometry

CURL = 0.3  # rad/s², curl pulse of the hand-made plan
CURL_TIME = 1.0  # s


@pytest.fixture(scope="module")
def st():
    return settings.load()


@pytest.fixture(scope="module")
def scenario():
    soil, env = config.load_soil("paper")
    return trajectory.Scenario(soil, env.w, env.b, Profile.linear(env.alpha))


def _inputs(t_c, s):
    """[N, 2] inputs; the pulse [t_c, t_c + 1 s] is spread over the intervals it overlaps (continuous in t_c)."""
    t = np.arange(s.N) * s.dt
    overlap = np.clip(np.minimum(t + s.dt, t_c + CURL_TIME) - np.maximum(t, t_c), 0.0, None)
    return np.column_stack([np.full(s.N, -0.01), CURL * overlap / s.dt])


@pytest.fixture(scope="module")
def plan(st, scenario):
    def exit_gap(t_c):
        x = trajectory.simulate(st.x0, _inputs(t_c, st), scenario, st)
        return x[-1, PlanState.Z_B] - float(geometry.pile_height(x[-1, PlanState.X_B], scenario.alpha)), x

    lo, hi = 0.0, 4.0  # early curl leaves the pile too early (gap > 0), late curl not at all
    assert exit_gap(lo)[0] > 0 > exit_gap(hi)[0]
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if exit_gap(mid)[0] > 0 else (lo, mid)
    _, x = exit_gap(lo)
    u = _inputs(lo, st)
    t = np.arange(st.N + 1) * st.dt
    assert trajectory.violations(x, u, scenario, st) == []
    return {"t": t, "x": x, "u": u, "t_c": lo}


@pytest.fixture(scope="module")
def rows(plan, scenario, st):
    return C.compare(plan["t"], plan["x"], scenario, st)


@pytest.fixture(scope="module")
def plan_area(rows):
    return rows[0]["area_m2"]


def test_rows_cover_every_family_with_finite_values(rows):
    names = [r["name"] for r in rows]
    assert names == ["optimal", *C.BEZIER_VARIANTS, "linear", "stepwise"]
    assert len(C.BEZIER_VARIANTS) >= 2
    for r in rows:
        for key in ("energy_J", "payload_kg", "energy_per_kg", "area_m2", "max_depth_m"):
            assert math.isfinite(r[key]), (r["name"], key)
        assert r["payload_kg"] > 0 and r["energy_J"] > 0 and r["max_depth_m"] > 0
        assert r["energy_per_kg"] == pytest.approx(r["energy_J"] / r["payload_kg"], rel=1e-12)


def test_paths_share_start_exit_and_time_grid(rows, plan, st):
    start, exit_ = plan["x"][0, 4:6], plan["x"][-1, 4:6]
    for r in rows[1:]:
        p = r["path"]
        assert np.allclose([p["x_b"][0], p["z_b"][0]], start, rtol=0, atol=1e-9), r["name"]
        assert np.allclose([p["x_b"][-1], p["z_b"][-1]], exit_, rtol=0, atol=1e-9), r["name"]
        assert np.allclose(p["t"], np.linspace(0.0, st.t_f, C.SAMPLES), rtol=0, atol=1e-12)


def test_constant_speed_along_each_path(rows):
    for r in rows[1:]:
        p = r["path"]
        step = np.hypot(np.diff(p["x_b"]), np.diff(p["z_b"]))
        # equal arc length per sample; a chord across a corner of the linear/stepwise polyline is shorter
        ok = np.abs(step / np.median(step) - 1.0) < 1e-3
        assert ok.mean() > 0.98, r["name"]


def _shoelace_area(x, z, alpha):
    """∮ of the polygon path S→E, then back along the (straight) surface: ∫ (p − z) dx for a path below it."""
    px = np.concatenate([x, [x[-1], x[0]]])
    pz = np.concatenate([z, geometry.pile_height(np.array([x[-1], x[0]]), alpha)])
    return 0.5 * float(np.sum(px * np.roll(pz, -1) - np.roll(px, -1) * pz))


def test_enclosed_area_matches_the_plan(rows, plan_area, scenario):
    assert plan_area > 0.03  # a real dig (here 0.064 m², 198 kg)
    for r in rows[1:]:
        p = r["path"]
        area = C.enclosed_area(p["x_b"], p["z_b"], scenario.profile)
        assert area == pytest.approx(plan_area, rel=1e-6, abs=0), r["name"]
        # independent check by the shoelace formula (the paths stay below the surface but for
        # slivers of ~1e-9 m² at the start, which lies 8e-5 m above the surface)
        assert _shoelace_area(p["x_b"], p["z_b"], scenario.alpha) == pytest.approx(plan_area, rel=1e-6), r["name"]


def test_payload_equals_designed_payload(rows, plan_area, plan, scenario):
    designed = scenario.theta.gamma * scenario.w * plan_area
    # Measured here: comparison paths 2.0e-5 … 4.1e-5 relative, the plan 4.4e-5.  With the exact
    # depth (p − z)⁺ the sampled payload matches γ·w·A to 1e-6 (discretisation only, below);
    # the rest is the smoothing d = ½(h + √(h² + ε²)), ε = 1 mm, which adds ≈ ε²/(4|h|) along the
    # path and ≤ ε/2 where it crosses the surface: a positive bias of ~2e-6 m² on A ≈ 0.064 m².
    for r in rows:
        assert r["payload_kg"] == pytest.approx(designed, rel=1e-4), r["name"]
        assert r["payload_kg"] >= designed * (1 - 1e-6), r["name"]  # smoothing only adds soil
    assert plan["x"][-1, PlanState.M_P] == pytest.approx(designed, rel=1e-4)
    for r in rows[1:]:
        p = r["path"]
        rate = geometry.payload_rate(np.gradient(p["x_b"], p["t"], edge_order=2), p["x_b"], p["z_b"],
                                     scenario.alpha, scenario.theta.gamma, scenario.w)
        exact = float(np.sum(0.5 * (rate[1:] + rate[:-1]) * np.diff(p["t"])))
        assert exact == pytest.approx(designed, rel=1e-5), r["name"]


def test_energy_is_energy_energy_of_the_path_states(rows, plan, scenario, st):
    assert rows[0]["energy_J"] == energy.energy(plan["t"], plan["x"], scenario, st.bucket).energy_J
    for r in rows[1:]:
        p = r["path"]
        states = C.path_states(p["t"], p["x_b"], p["z_b"], scenario, st)
        report = energy.energy(p["t"], states, scenario, st.bucket)
        assert r["energy_J"] == report.energy_J and r["payload_kg"] == report.payload_kg, r["name"]
        # identical start conditions: empty bucket, the plan's tilt Φ(0) and start point
        start = [PlanState.M_P, PlanState.TILT, PlanState.X_B, PlanState.Z_B]
        assert np.allclose(states[0, start], np.asarray(st.x0)[start], rtol=0, atol=1e-12)


def test_plan_evaluation_does_not_depend_on_the_grid(rows, plan, scenario, st):
    """The plan on its own 51 samples and its Hermite-densified path through path_states agree."""
    pt, px, pz = C.plan_path(plan["t"], plan["x"], st)
    assert np.allclose(px[::10], plan["x"][:, PlanState.X_B], atol=1e-12)
    assert np.allclose(pz[::10], plan["x"][:, PlanState.Z_B], atol=1e-12)
    dense = energy.energy(pt, C.path_states(pt, px, pz, scenario, st), scenario, st.bucket)
    assert dense.energy_per_kg == pytest.approx(rows[0]["energy_per_kg"], rel=2e-4)  # measured 2.4e-5


@pytest.mark.parametrize("refine", [1, 10])
def test_path_states_recovers_simulated_states(plan, scenario, st, refine):
    """Round trip: trajectory.simulate from known inputs → (x_b, z_b) → path_states → (v_b, ω_b, Φ).

    The inputs are piecewise constant, so the tip acceleration jumps where they switch and the
    central difference of np.gradient is off there by exactly Δa·dt/4: for ω_b, Δu_r·dt/4 with
    the largest switch Δu_r (0.24 and 0.3 rad/s² here: 6.0e-3 rad/s at dt = 0.1 s, measured
    6.0e-3; 6.0e-4 at 0.01 s, measured 6.0e-4).  Elsewhere the error is O(dt²) (v_b, whose input
    never switches: 1.1e-4 m/s at 0.1 s, 1.3e-6 at 0.01 s).  Φ integrates ω_b (8.1e-4 rad at
    0.1 s, 8.2e-6 at 0.01 s).  m_p is only checked at the finer grid (trapezoid vs RK4).
    """
    fine = st.with_(N=st.N * refine, dt=st.dt / refine)
    u = np.repeat(plan["u"], refine, axis=0)  # the same input signal, sampled finer
    x = trajectory.simulate(st.x0, u, scenario, fine)
    t = np.arange(fine.N + 1) * fine.dt
    position = [PlanState.X_B, PlanState.Z_B]
    states = C.path_states(t, x[:, PlanState.X_B], x[:, PlanState.Z_B], scenario, fine)
    jump = np.max(np.abs(np.diff(u[:, PlanInput.U_R])))
    err = np.abs(states - x).max(axis=0)
    assert err[PlanState.OMEGA_B] <= 1.1 * jump * fine.dt / 4 + 2e-4 * refine**-2
    assert err[PlanState.V_B] <= 3e-4 * refine**-2
    assert err[PlanState.TILT] <= 2e-3 * refine**-2
    assert np.array_equal(states[:, position], x[:, position])
    if refine > 1:
        assert err[PlanState.M_P] <= 1e-5 * x[-1, PlanState.M_P]  # measured 7.5e-6 relative


def test_stepwise_path_is_a_staircase(rows, scenario):
    p = next(r for r in rows if r["name"] == "stepwise")["path"]
    dx, dz = np.diff(p["x_b"]), np.diff(p["z_b"])

    def runs(mask):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
        return [(a, b) for a, b in zip(edges[::2], edges[1::2]) if b - a >= 3]  # >= 3 segments in a row

    drives = runs((np.abs(dz) <= 1e-12) & (dx > 0))
    lifts = runs((np.abs(dx) <= 1e-12) & (dz > 0))
    assert len(drives) == C.STEPS and len(lifts) == C.STEPS
    assert drives[0][0] == 0 and lifts[-1][1] == len(dx)  # drive in from the start, lift out to the exit
    # every drive ends at the same trigger depth D ("resistance rises"), every intermediate lift at e < D
    x_d, z_d = p["x_b"][[b for _, b in drives]], p["z_b"][[b for _, b in drives]]
    depth_at_lift = geometry.depth(x_d, z_d, scenario.alpha)
    assert np.ptp(depth_at_lift) < 5e-3 and depth_at_lift.min() > 0.1


def test_linear_path_has_two_segments(rows, plan, st, scenario):
    p = next(r for r in rows if r["name"] == "linear")["path"]
    heading = np.arctan2(np.diff(p["z_b"]), np.diff(p["x_b"]))
    assert np.sum(np.abs(np.diff(heading)) > 1e-6) <= 2  # one corner (cut by at most two chords)
    assert np.ptp(heading[:10]) < 1e-9 and np.ptp(heading[-10:]) < 1e-9
    # the corner is the deepest point, at the x of the plan's deepest point
    pt, px, pz = C.plan_path(plan["t"], plan["x"], st)
    k = np.argmax(geometry.depth(p["x_b"], p["z_b"], scenario.alpha))
    assert p["x_b"][k] == pytest.approx(px[np.argmax(geometry.depth(px, pz, scenario.alpha))], abs=2e-3)


def test_generators_reject_unmatchable_areas(plan, scenario, st):
    start, exit_ = plan["x"][0, 4:6], plan["x"][-1, 4:6]
    span = exit_[0] - start[0]
    one_step = 0.5 * span**2 * math.tan(scenario.alpha)  # the largest staircase: one drive, one lift
    with pytest.raises(ValueError, match="outside the family"):
        C.stepwise_path(start, exit_, 1.2 * one_step, scenario.profile, st.t_f)
    with pytest.raises(ValueError, match="outside the family"):  # below the e = 0 teeth of MAX_STEPS (1/MAX_STEPS)
        C.stepwise_path(start, exit_, 0.8 / C.MAX_STEPS * one_step, scenario.profile, st.t_f)


def test_an_area_below_the_three_step_family_is_matched_with_more_steps(plan, scenario, st):
    start, exit_ = plan["x"][0, 4:6], plan["x"][-1, 4:6]
    one_step = 0.5 * (exit_[0] - start[0]) ** 2 * math.tan(scenario.alpha)
    area = 0.9 / C.STEPS * one_step  # below the 3-step teeth, above the 4-step ones
    _, xs, zs = C.stepwise_path(start, exit_, area, scenario.profile, st.t_f)
    assert C.enclosed_area(xs, zs, scenario.profile) == pytest.approx(area, rel=C.AREA_RTOL)
    lifts = np.flatnonzero((np.abs(np.diff(xs)) <= 1e-12) & (np.diff(zs) > 1e-9))
    assert len(np.flatnonzero(np.diff(lifts) > 1)) + 1 == C.STEPS + 1  # one more lift (runs of vertical segments)
    with pytest.raises(ValueError, match="no area"):
        C.linear_path(start, exit_, 0.0, scenario.profile, st.t_f)


def test_compare_skips_a_family_it_cannot_match(plan, scenario, st, monkeypatch):
    monkeypatch.setitem(C.BEZIER_VARIANTS, "bezier_chord", (0.0, 0.0, 0.0, 0.0))  # always the chord: A = 0
    with pytest.raises(ValueError):
        C.compare(plan["t"], plan["x"], scenario, st)
    skipped = []
    rows = C.compare(plan["t"], plan["x"], scenario, st, skipped=skipped)
    assert [s["name"] for s in skipped] == ["bezier_chord"]
    assert "bezier_chord" not in [r["name"] for r in rows] and len(rows) == 5


def test_compare_json_and_plot(plan, scenario, st, rows, tmp_path):
    doc = C.compare_json({"t": plan["t"].tolist(), "x": plan["x"].tolist()}, scenario, st)
    text = json.dumps(doc)
    assert set(doc) >= {"paths", "plan_area_m2", "soil", "alpha", "skipped"}
    assert doc["skipped"] == [] and doc["alpha"] == scenario.alpha and doc["soil"] == scenario.theta.as_dict()
    assert doc["plan_area_m2"] == pytest.approx(rows[0]["area_m2"], rel=1e-12)
    assert [r["name"] for r in json.loads(text)["paths"]] == [r["name"] for r in rows]
    for a, b in zip(doc["paths"], rows):
        assert a["energy_per_kg"] == pytest.approx(b["energy_per_kg"], rel=1e-12)
        assert len(a["path"]["x_b"]) == len(b["path"]["x_b"])
    out = tmp_path / "comparison.png"
    C.plot_comparison(doc, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    C.plot_comparison(rows, tmp_path / "rows.png", profile=scenario.profile)
    assert (tmp_path / "rows.png").stat().st_size > 10_000
    with pytest.raises(ValueError):
        C.compare_json({"t": plan["t"].tolist()}, scenario, st)


def test_plan_must_start_at_x0(plan, scenario, st):
    x = plan["x"].copy()
    x[0, PlanState.X_B] += 0.01
    with pytest.raises(ValueError, match="x0"):
        C.compare(plan["t"], x, scenario, st)


def test_the_verdict_names_each_path_that_beats_the_plan_by_more_than_the_tolerance(rows):
    """verdict: the plan beats or equals a path while its J/kg is at most (1 + rtol) times the path's."""
    plan = rows[0]["energy_per_kg"]
    edited = [rows[0], {**rows[1], "energy_per_kg": plan / (1 + 0.9e-4)}, {**rows[2], "energy_per_kg": plan / (1 + 1.1e-4)},
              {**rows[3], "energy_per_kg": 2 * plan}]
    v = C.verdict(edited, rtol=1e-4)
    assert v["compared"] == [r["name"] for r in rows[1:4]] and not v["beats_or_equals_all"]
    assert [(b["name"], b["breaks"]) for b in v["beaten_by"]] == [(rows[2]["name"], rows[2]["breaks"])]
    assert v["beaten_by"][0]["lower_by"] == pytest.approx(1.1e-4 / (1 + 1.1e-4), rel=1e-9)
    assert C.verdict(edited[:2], rtol=1e-4)["beats_or_equals_all"]


def test_planner_constraints_broken_names_the_bound_the_start_state_and_the_input(plan, st):
    """The hand-made plan keeps every constraint of the planner; the same path with the tilt lowered by 0.1 rad and
    a v_b kink does not, and each broken constraint is named with its extreme."""
    t, x = plan["t"], plan["x"]
    assert C.planner_constraints_broken(t, x, st) == []
    bad = x.copy()
    bad[:, PlanState.TILT] -= 0.1
    bad[20:, PlanState.V_B] += 0.5  # a 0.5 m/s step in one 0.1 s interval: u_l = −0.01 + 2.5 m/s² (central differences)
    assert C.planner_constraints_broken(t, bad, st) == [
        f"tilt >= 0 rad (min {x[:, PlanState.TILT].min() - 0.1:.3g})", "u_l <= 1 m/s^2 (max 2.49)", "tilt(0) = 0 rad (-0.1)"]
