"""Planner: plans satisfy their own constraints (checked independently), repeatability, warm starts, failure handling."""

import dataclasses
import json
import math

import numpy as np
import pytest

from wlctl.planning.profile import Profile
from wlctl import cli, config
from wlctl.soil import beta, geometry
from wlctl.planning import settings as planner_settings
from wlctl.planning import dynamics
from wlctl.planning import planner as planner_module
from wlctl.planning.planner import Planner
from wlctl.planning.template import fallback
from wlctl.planning.trajectory import Scenario, violations
from wlctl.planning.variables import PlanInput, PlanState, vector

SETTINGS = planner_settings.load()
SOIL, ENV = config.load_soil("paper")


def independent_rhs(x, u, gamma, w, alpha, r, theta_angle, eps):
    """Eqs. 14–17 written out again here: x = [m_p, v_b, ω_b, Φ, x_b, z_b], u = [u_l, u_r]."""
    m_p, v, om, phi, xb, zb = x
    x_dot = (v + r * om * np.cos(theta_angle)) * np.cos(phi) - r * om * np.sin(theta_angle) * np.sin(phi)
    z_dot = (v + r * om * np.cos(theta_angle)) * np.sin(phi) + r * om * np.sin(theta_angle) * np.cos(phi)
    h = np.tan(alpha) * max(xb, 0.0) - zb
    depth = 0.5 * (h + np.sqrt(h * h + eps * eps))
    return np.array([gamma * w * x_dot * depth, u[0], u[1], om, x_dot, z_dot])


def independent_rk4(x0, inputs, dt, **kw):
    states = [np.asarray(x0, float)]
    for u in inputs:
        x = states[-1]
        k1 = independent_rhs(x, u, **kw)
        k2 = independent_rhs(x + 0.5 * dt * k1, u, **kw)
        k3 = independent_rhs(x + 0.5 * dt * k2, u, **kw)
        k4 = independent_rhs(x + dt * k3, u, **kw)
        states.append(x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    return np.array(states)


def assert_feasible(plan, m_min=SETTINGS.m_min):
    b = SETTINGS.bucket
    replay = independent_rk4(plan.x[0], plan.u, SETTINGS.dt, gamma=SOIL.gamma, w=ENV.w, alpha=ENV.alpha, r=b.r,
                             theta_angle=b.Theta, eps=b.depth_eps)
    np.testing.assert_allclose(replay, plan.x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(plan.x[0], SETTINGS.x0, rtol=0, atol=1e-9)
    tol = 1e-6
    assert np.all(plan.x >= np.array(SETTINGS.x_lower) - tol) and np.all(plan.x <= np.array(SETTINGS.x_upper) + tol)
    assert np.all(plan.u >= np.array(SETTINGS.u_lower) - tol) and np.all(plan.u <= np.array(SETTINGS.u_upper) + tol)
    assert plan.x[-1, PlanState.M_P] >= m_min - 1e-3
    assert abs(plan.x[-1, PlanState.Z_B] - np.tan(ENV.alpha) * plan.x[-1, PlanState.X_B]) <= 1e-4


@pytest.fixture(scope="module", params=["fatrop", "ipopt"])
def planner(request):
    return Planner(SETTINGS, ENV.w, ENV.b, request.param)


def test_optimal_plan_satisfies_every_constraint(planner):
    plan = planner.plan(SOIL, ENV.alpha, warm_start=False)
    assert plan.success and plan.status == "optimal" and not plan.fallback
    assert_feasible(plan)
    assert plan.energy.payload_kg == pytest.approx(plan.x[-1, PlanState.M_P])
    assert 0 < plan.energy.energy_per_kg < 100


def test_repeated_cold_solves_are_identical(planner):
    first = planner.plan(SOIL, ENV.alpha, warm_start=False)
    second = planner.plan(SOIL, ENV.alpha, warm_start=False)
    assert first.x.tobytes() == second.x.tobytes() and first.u.tobytes() == second.u.tobytes()


def test_warm_replan_for_a_new_soil(planner):
    cold = planner.plan(SOIL, ENV.alpha, warm_start=False)
    new_soil = SOIL.replace(k_c=1.2 * SOIL.k_c, n=0.97, C=600.0)
    warm = planner.plan(new_soil, ENV.alpha)
    assert warm.success and warm.warm
    assert warm.iterations < cold.iterations
    fresh = planner.plan(new_soil, ENV.alpha, warm_start=False)
    np.testing.assert_allclose(warm.x, fresh.x, atol=1e-4)  # the same optimum either way


@pytest.mark.parametrize("k", [10, 25, 40])
def test_a_replan_from_the_plans_own_state_ends_where_the_plan_ends(planner, k):
    """Bellman's principle of optimality: from the optimal plan's state at t_k, over the time left and for the same
    payload, the optimum is the rest of the plan; on the re-plan's finer grid (N intervals of (t_f - t_k)/N) it ends
    where the plan ends, to well within a millimetre, and sweeps the same payload.  The re-plan is independently
    feasible (RK4 written out again, at its own interval), starts from x_k, and the plans between digs keep their
    warm start (the "dig" slot)."""
    plan = planner.plan(SOIL, ENV.alpha, warm_start=False)
    kept = planner._last["dig"]
    left = plan.t[-1] - plan.t[k]
    replan = planner.plan(SOIL, ENV.alpha, x0=plan.x[k], m_min=SETTINGS.m_min, horizon_s=left, warm_slot="replan",
                          start_slot="dig")
    assert replan.success and replan.warm and planner._last["dig"] is kept
    assert replan.t[-1] == pytest.approx(left, abs=1e-12) and len(replan.t) == SETTINGS.N + 1
    np.testing.assert_allclose(replan.x[0], plan.x[k], atol=1e-9)
    b = SETTINGS.bucket
    redo = independent_rk4(replan.x[0], replan.u, left / SETTINGS.N, gamma=SOIL.gamma, w=ENV.w, alpha=ENV.alpha, r=b.r,
                           theta_angle=b.Theta, eps=b.depth_eps)
    np.testing.assert_allclose(redo, replan.x, rtol=0, atol=1e-6)
    ends = [PlanState.X_B, PlanState.Z_B]
    np.testing.assert_allclose(replan.x[-1, ends], plan.x[-1, ends], atol=2e-4)
    assert replan.x[-1, PlanState.M_P] == pytest.approx(plan.x[-1, PlanState.M_P], abs=0.05)


@pytest.mark.parametrize("horizon", [0.0, -1.0, math.nan, math.inf])
def test_a_horizon_that_is_not_a_positive_time_is_refused(planner, horizon):
    with pytest.raises(ValueError, match="horizon_s"):
        planner.plan(SOIL, ENV.alpha, horizon_s=horizon)


def test_a_failed_warm_start_falls_back_to_the_cold_start(planner, monkeypatch):
    """The warm solver's run is reported failed: the plan is the cold solve's from the zero-input trajectory, bit for
    bit the plan of a cold start, and counts the iterations of both runs."""
    planner.plan(SOIL, ENV.alpha, warm_start=False)
    new_soil = SOIL.replace(k_c=1.2 * SOIL.k_c, n=0.97, C=600.0)
    real_solve, warm_runs = planner.warm.solve, []

    def failing(*args):
        result = real_solve(*args)
        warm_runs.append(result["iterations"])
        return {**result, "success": False, "status": "failed by the test"}

    monkeypatch.setattr(planner.warm, "solve", failing)
    plan = planner.plan(new_soil, ENV.alpha)
    monkeypatch.undo()
    cold = planner.plan(new_soil, ENV.alpha, warm_start=False)
    assert len(warm_runs) == 1 and plan.success and not plan.warm
    assert plan.x.tobytes() == cold.x.tobytes() and plan.u.tobytes() == cold.u.tobytes()
    assert plan.iterations == warm_runs[0] + cold.iterations


def test_a_successful_warm_start_does_not_simulate_the_cold_start(planner, monkeypatch):
    planner.plan(SOIL, ENV.alpha, warm_start=False)
    calls = []
    real = planner_module.simulate
    monkeypatch.setattr(planner_module, "simulate", lambda *args: calls.append(1) or real(*args))
    warm = planner.plan(SOIL.replace(k_c=1.2 * SOIL.k_c), ENV.alpha)
    assert warm.success and warm.warm and calls == []
    planner.plan(SOIL, ENV.alpha, warm_start=False)
    assert calls == [1]  # the cold start is simulated when the cold solve runs


def test_both_solvers_find_the_same_optimum():
    plans = [Planner(SETTINGS, ENV.w, ENV.b, s).plan(SOIL, ENV.alpha) for s in ("fatrop", "ipopt")]
    assert all(p.success for p in plans)
    np.testing.assert_allclose(plans[0].x, plans[1].x, atol=1e-5)
    assert plans[0].energy.energy_J == pytest.approx(plans[1].energy.energy_J, rel=1e-6)


@pytest.mark.parametrize("name", ["sand", "gravel", "dirt"])
def test_plans_for_other_soils(planner, name):
    soil, env = config.load_soil(name)
    plan = planner.plan(soil, env.alpha, warm_start=False)
    assert plan.success, plan.status
    assert not violations(plan.x, plan.u, plan.scenario, plan.settings)


def test_infeasible_request_returns_a_clear_failure_and_a_feasible_fallback(planner):
    plan = planner.plan(SOIL, ENV.alpha, m_min=5000.0)
    assert not plan.success and plan.fallback
    assert "no optimal plan" in plan.status and "payload" in plan.status
    assert_feasible(plan, m_min=0.0)  # dynamics, bounds, exit hold; only the payload is short
    assert plan.violations == (f"payload {plan.x[-1, PlanState.M_P]:.1f} kg < m_min 5000 kg",)


def test_where_the_s_margin_binds_the_fee_is_taken_at_the_raised_slope_and_the_soil_is_kept(planner):
    bucket, tilt_min = SETTINGS.bucket, SETTINGS.x_lower[PlanState.TILT]
    rake_max = geometry.rake_angle(tilt_min, bucket.rho0)
    delta = math.pi / 2 + ENV.alpha - beta.SIN_MARGIN - rake_max - 0.785 + 0.05  # binds at the largest rakes
    soil = SOIL.replace(delta=delta, phi=0.785)
    plan = planner.plan(soil, ENV.alpha)
    assert plan.success and plan.status == "optimal" and plan.scenario.theta == soil
    assert_feasible(plan)
    rho = geometry.rake_angle(plan.x[:, PlanState.TILT], bucket.rho0)
    # by hand: the S-margin binds where pi/2 - alpha > pi - eps - (rho + delta + phi); there alpha is raised to the edge
    edge = rho + delta + 0.785 + beta.SIN_MARGIN - math.pi / 2
    expected = np.maximum(ENV.alpha, edge)
    used = dynamics.failure_slope(np.full_like(rho, ENV.alpha), rho, soil)
    assert np.any(edge > ENV.alpha) and np.allclose(used, expected, rtol=0, atol=1e-12)
    assert np.all(beta.s_margin_inactive(used, rho, delta, 0.785) | np.isclose(used, edge, atol=1e-12))


def test_a_soil_outside_the_failure_angle_model_on_any_slope_is_refused(planner):
    plan = planner.plan(SOIL.replace(delta=1.0, phi=1.0), ENV.alpha)  # rho0 + delta + phi + eps - pi/2 = 1.48 > 1.2 rad
    assert not plan.success and "failure-angle model" in plan.status and plan.fallback


@pytest.mark.parametrize("theta,alpha,m_min,message", [
    ({"gamma": 1.6e9}, ENV.alpha, None, r"theta.gamma must lie in \[50, 6000\] kg/m\^3"),  # the solver never ended
    ({"phi": 31.0}, ENV.alpha, None, r"theta.phi must lie in \[0, 1\] rad, got 31.0 \(an angle in degrees"),
    ({}, math.nan, None, "alpha must be finite"),
    ({}, ENV.alpha, math.nan, "must be finite: m_min"),  # the solver never ended
])
def test_the_solver_is_never_started_on_impossible_numbers(planner, theta, alpha, m_min, message):
    with pytest.raises(ValueError, match=message):
        planner.plan(SOIL.replace(**theta), alpha, m_min=m_min)


@pytest.mark.parametrize("edit,message", [
    (("N = 50", "N = 1000000"), r"need N in \[2, 1000\]"),  # an NLP that takes hours to build
    (("N = 50", "N = 2.5"), r"\[horizon\] N must be a whole number, got 2.5"),
    (("max_iter = 150", 'max_iter = "150"'), r"\[solver\] max_iter must be a whole number"),
    (("m_min_kg = 150.0", "m_min_kg = nan"), r"\[task\] m_min_kg must be finite, got nan"),
    (("r_m = 0.6", "r_m = inf"), r"\[bucket\] r_m must be finite, got inf"),
    (("[bounds]", "[limits]"), r"missing \[bounds\] table"),
    (("tilt_rad = [0.0, 0.69]", "tilt_rad = [0.0]"), r"\[bounds\] tilt_rad must be a list of 2 finite numbers \[low, high\]"),
    (("dt_s = 0.1", "dt_s = 0.1\ndt_ms = 100"), r"\[horizon\] has unknown key\(s\) dt_ms"),
    (('kind = "power2"', 'kind = "energy_per_kg"'), r"planner.toml: unknown cost 'energy_per_kg'; choose one of power2, energy"),
    (('kind = "power2"', "kind = 2"), r"\[cost\] kind must be a non-empty string, got 2"),
    (("E_ref_J = 3000.0", "E_ref_J = 0.0"), r"E_ref > 0 J, got .* E_ref 0.0"),
    (("E_ref_J = 3000.0", "E_ref_J = nan"), r"\[cost\] E_ref_J must be finite, got nan"),
])
def test_bad_planner_configs_are_refused_naming_the_value(tmp_path, edit, message):
    path = tmp_path / "planner.toml"
    text = (config.config_dir() / "planner.toml").read_text()
    assert edit[0] in text
    path.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(config.ConfigError, match=message):
        planner_settings.load(path)


def test_the_planners_blade_is_the_machines(monkeypatch):
    """ρ₀ and the blade length come from the machine config (configs/loader.toml [bucket]: 1.0 rad, 1.0 m), not
    from planner.toml: a machine with another chord gives the planner that chord."""
    assert (SETTINGS.bucket.rho0, SETTINGS.bucket.blade_length) == (1.0, 1.0)
    machine = planner_settings.load_loader()
    monkeypatch.setattr(planner_settings, "load_loader", lambda: dataclasses.replace(machine, rho0=0.9, blade_length=1.2))
    bucket = planner_settings.load().bucket
    assert (bucket.rho0, bucket.blade_length) == (0.9, 1.2)


@pytest.mark.parametrize("name", ["paper", "sand", "gravel", "dirt"])
def test_fallback_template_is_feasible(name):
    soil, env = config.load_soil(name)
    x, u, found = fallback(Scenario(soil, env.w, env.b, Profile.linear(env.alpha)), SETTINGS)
    assert found == []
    assert x[-1, PlanState.M_P] >= SETTINGS.m_min


def test_plan_cli_json_and_exit_codes(tmp_path):
    out, png = tmp_path / "plan.json", tmp_path / "plan.png"
    assert cli.main(["plan", "--soil", "configs/soils/paper.toml", "--solver", "ipopt", "--plot", str(png),
                     "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["success"] is True and doc["solver"] == "ipopt"
    assert len(doc["t"]) == SETTINGS.N + 1 and np.shape(doc["x"]) == (SETTINGS.N + 1, 6) and np.shape(doc["u"]) == (SETTINGS.N, 2)
    for key in ("r", "Theta", "w", "b", "alpha", "F_B", "dt", "N", "m_min", "P_ref", "lambda", "x0"):
        assert key in doc["settings"], key
    for key in ("solve_time_s", "build_time_s", "iterations", "energy_J", "payload_kg", "energy_per_kg", "status"):
        assert key in doc, key
    assert png.stat().st_size > 10_000
    assert cli.main(["plan", "--m-min", "5000", "--json", str(out)]) == 3
    doc = json.loads(out.read_text())
    assert doc["success"] is False and "no optimal plan" in doc["status"]


def test_compare_cli_evaluates_plan_and_matched_paths(tmp_path):
    plan_json, out, png = tmp_path / "plan.json", tmp_path / "cmp.json", tmp_path / "cmp.png"
    assert cli.main(["plan", "--json", str(plan_json)]) == 0
    assert cli.main(["compare", "--plan", str(plan_json), "--plot", str(png), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    names = [row["name"] for row in doc["paths"]]
    assert names[0] == "optimal" and {"linear", "stepwise"} <= set(names) and any(n.startswith("bezier") for n in names)
    plan = json.loads(plan_json.read_text())
    assert doc["paths"][0]["energy_J"] == pytest.approx(plan["energy_J"], rel=1e-9)  # the one energy function
    for row in doc["paths"]:
        assert row["area_m2"] == pytest.approx(doc["plan_area_m2"], rel=1e-6)
        assert row["payload_kg"] == pytest.approx(plan["payload_kg"], rel=1e-3)
        assert row["energy_per_kg"] > 0
    assert png.stat().st_size > 10_000
    assert cli.main(["compare", "--plan", str(tmp_path / "missing.json"), "--json", str(out)]) == 2


def test_plan_and_compare_cli_with_the_energy_cost(tmp_path, capsys):
    """``plan --cost energy`` plans with the energy cost and records it; ``compare`` says which cost the plan was made
    with and whether it beats or equals every comparison path, consistently with its own rows."""
    plan_json, out = tmp_path / "plan.json", tmp_path / "cmp.json"
    assert cli.main(["plan", "--soil", "sand", "--cost", "energy", "--json", str(plan_json)]) == 0
    plan = json.loads(plan_json.read_text())
    assert plan["success"] and plan["settings"]["cost"] == "energy"
    capsys.readouterr()
    assert cli.main(["compare", "--plan", str(plan_json), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["cost"] == "energy" and "the plan was made with the energy cost" in text
    verdict, rows = doc["verdict"], doc["paths"]
    beaten_by = [r["name"] for r in rows[1:] if rows[0]["energy_per_kg"] > (1 + verdict["rtol"]) * r["energy_per_kg"]]
    assert verdict["compared"] == [r["name"] for r in rows[1:]] and len(rows) == 5
    assert [b["name"] for b in verdict["beaten_by"]] == beaten_by and verdict["beats_or_equals_all"] == (not beaten_by)
    assert ("beats or equals every comparison path" in text) == (not beaten_by)
    for name in beaten_by:  # each one that beats the plan is named with the constraints of the planner it breaks
        row = next(r for r in rows if r["name"] == name)
        assert f"{name} {row['energy_per_kg']:.2f} J/kg" in text and all(b in text for b in row["breaks"])


# --------------------------------------------------------------------------- eq. 18 and the cost, by hand


def test_excavation_power_out_of_the_soil_is_lifting_the_bucket_weight():
    """Eq. (18) with the tip well above the pile (the soil forces vanish): P_r = F_B·ż_b, the power that lifts the
    bucket's weight, with ż_b the vertical part of the tip velocity: v_b along the bucket at the tilt Φ plus r·ω at
    Θ beyond it (eqs. 15–16), ż_b = v_b·sin Φ + r·ω·sin(Φ + Θ)."""
    b = SETTINGS.bucket
    for tilt, v_b, omega in ((0.4, 0.5, 0.3), (0.0, 0.2, -0.6), (0.65, 0.8, 0.9)):
        state = [0.0, v_b, omega, tilt, 0.0, 0.8]  # x_b = 0: the pile is at z = 0 there, the tip 0.8 m above it
        z_dot = v_b * np.sin(tilt) + b.r * omega * np.sin(tilt + b.Theta)
        p_r = float(dynamics.power(state, SOIL, Profile.linear(ENV.alpha), ENV.w, ENV.b, b))
        # the smoothed depth there is ε²/(4·0.8 m) ≈ 3e-7 m: its soil forces add milliwatts
        assert p_r == pytest.approx(b.F_B * z_dot, rel=0, abs=0.05), (tilt, v_b, omega)


def test_excavation_power_level_in_the_soil_is_the_tangential_force_times_the_speed():
    """Eq. (18) at tilt 0 without rotation, the tip in the soil: the bucket moves along T only, so P_r = F^T·v_b (the
    bucket weight, vertical, does no work on a horizontal motion)."""
    b = SETTINGS.bucket
    state = [20.0, 0.4, 0.0, 0.0, 0.5, 0.2]
    f_t, _ = dynamics.tip_forces(state, SOIL, Profile.linear(ENV.alpha), ENV.w, ENV.b, b)
    assert float(f_t) > 100.0
    assert float(dynamics.power(state, SOIL, Profile.linear(ENV.alpha), ENV.w, ENV.b, b)) == pytest.approx(float(f_t) * 0.4, rel=1e-12)


def test_the_cost_is_the_power_sum_plus_lambda_times_the_input_rate_sum():
    """The NLP's cost (nlp.py docstring): Σ_{i=1..N} (P_r(x_i)/P_ref)² + λ Σ_{k=1..N−1} ‖(u_k − u_{k−1})/ΔT‖².  Two
    input sequences on the same states: their costs differ by exactly λ times the difference of their rate sums
    (written out here); and the power part is the sum over the states."""
    from wlctl.planning.nlp import ShootingNLP

    nlp = ShootingNLP(SETTINGS, ENV.w, ENV.b, "ipopt")
    scenario = Scenario(SOIL, ENV.w, ENV.b, Profile.linear(ENV.alpha))
    x, _, _ = fallback(scenario, SETTINGS)
    n, dt = SETTINGS.N, SETTINGS.dt
    rng = np.random.default_rng(3)
    u1, u2 = rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (n, 2))
    p = nlp.parameters(SOIL, SETTINGS.x0, Profile.linear(ENV.alpha), SETTINGS.m_min)

    def cost(u):
        return float(nlp.cost(nlp.pack(x, u), p))

    def rate_sum(u):
        return sum(((u[k, 0] - u[k - 1, 0]) / dt) ** 2 + ((u[k, 1] - u[k - 1, 1]) / dt) ** 2 for k in range(1, n))

    lam = SETTINGS.lam
    assert lam * abs(rate_sum(u1) - rate_sum(u2)) > 1e-3  # the rate term is not lost in the power sum's rounding
    assert cost(u1) - cost(u2) == pytest.approx(lam * (rate_sum(u1) - rate_sum(u2)), rel=1e-9)
    power_sum = sum((float(dynamics.power(list(x[i]), SOIL, Profile.linear(ENV.alpha), ENV.w, ENV.b, SETTINGS.bucket))
                     / SETTINGS.P_ref) ** 2 for i in range(1, n + 1))
    assert cost(u1) == pytest.approx(power_sum + lam * rate_sum(u1), rel=1e-9)


def test_the_energy_cost_is_the_trapezoid_energy_over_E_ref_plus_lambda_times_the_input_rate_sum():
    """The energy cost (nlp.py docstring): E/E_ref + λ Σ_{k=1..N−1} ‖(u_k − u_{k−1})/ΔT‖², E the trapezoid rule of P_r
    (eq. 18) over the plan's N+1 nodes, written out here; it is the energy the plan reports (energy.energy), in J."""
    from wlctl.planning.energy import energy
    from wlctl.planning.nlp import ShootingNLP

    settings = SETTINGS.with_(cost="energy")
    nlp = ShootingNLP(settings, ENV.w, ENV.b, "ipopt")
    scenario = Scenario(SOIL, ENV.w, ENV.b, Profile.linear(ENV.alpha))
    x, _, _ = fallback(scenario, settings)
    n, dt = settings.N, settings.dt
    x[-5:, PlanState.V_B] = -0.3  # the tip backing down out of the pile at the end: negative power, counted as it is
    u = np.random.default_rng(4).uniform(-1, 1, (n, 2))
    p = nlp.parameters(SOIL, settings.x0, Profile.linear(ENV.alpha), settings.m_min)
    p_r = [float(dynamics.power(list(x[i]), SOIL, Profile.linear(ENV.alpha), ENV.w, ENV.b, settings.bucket)) for i in range(n + 1)]
    e = sum(0.5 * dt * (p_r[k] + p_r[k + 1]) for k in range(n))  # J
    assert min(p_r) < -100.0 and e > 0  # signed: a positive part (clipping) would change the cost by > 10 J
    rate_sum = sum(((u[k, 0] - u[k - 1, 0]) / dt) ** 2 + ((u[k, 1] - u[k - 1, 1]) / dt) ** 2 for k in range(1, n))
    assert float(nlp.cost(nlp.pack(x, u), p)) == pytest.approx(e / settings.E_ref + settings.lam * rate_sum, rel=1e-9)
    assert energy(np.arange(n + 1) * dt, x, scenario, settings.bucket).energy_J == pytest.approx(e, rel=1e-12)


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_the_energy_cost_plans_less_energy_than_the_paper_cost_and_warm_starts(solver):
    """The same dig with either cost: the energy cost's plan needs less energy for the same payload (both at m_min);
    a warm re-plan for the next soil converges, warm, to the cold re-plan's optimum (its energy to 1e-6; the energy
    optimum is flat, so the states agree to 1e-2 only; iteration counts: tools/bench_planner.py)."""
    paper = Planner(SETTINGS, ENV.w, ENV.b, solver).plan(SOIL, ENV.alpha)
    planner = Planner(SETTINGS.with_(cost="energy"), ENV.w, ENV.b, solver)
    cold = planner.plan(SOIL, ENV.alpha, warm_start=False)
    assert cold.success and paper.success and cold.settings.cost == "energy"
    assert_feasible(cold)
    assert cold.energy.payload_kg == pytest.approx(paper.energy.payload_kg, abs=1e-3)
    assert cold.energy.energy_J < paper.energy.energy_J - 5.0  # measured 1962 J → 1948 J
    new_soil = SOIL.replace(k_c=1.1 * SOIL.k_c, n=SOIL.n + 0.02, C=SOIL.C + 30.0)
    warm = planner.plan(new_soil, ENV.alpha)
    fresh = planner.plan(new_soil, ENV.alpha, warm_start=False)
    assert warm.success and warm.warm and fresh.success
    assert warm.energy.energy_J == pytest.approx(fresh.energy.energy_J, rel=1e-6)
    np.testing.assert_allclose(warm.x, fresh.x, atol=1e-2)


# --------------------------------------------------------------------------- named states and inputs


def test_the_named_states_and_inputs_are_the_settings_order():
    """PlanState/PlanInput index the vectors whose bounds and x0 configs/planner.toml gives in STATE_NAMES order."""
    assert [s.name.lower() for s in PlanState] == list(planner_settings.STATE_NAMES)
    assert [u.name.lower() for u in PlanInput] == list(planner_settings.INPUT_NAMES)


def test_vector_puts_named_parts_in_index_order():
    assert vector({s: s.name for s in reversed(PlanState)}) == ["M_P", "V_B", "OMEGA_B", "TILT", "X_B", "Z_B"]
    assert vector({PlanInput.U_R: 2.0, PlanInput.U_L: 1.0}) == [1.0, 2.0]
    with pytest.raises(KeyError):
        vector({PlanState.M_P: 0.0})
