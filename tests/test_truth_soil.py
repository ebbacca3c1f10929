"""The simulator's truth soil model (wlctl/sim/truth_soil.py): limits, β search, inertia, variability, FEE gap.

Reference formulas here are written out independently of the module: McKyes' horizontal-surface
factors in cot-form, and the wedge force by a direct 2×2 solve of the wedge's force balance.
"""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from wlctl.config import load_soil
from wlctl.sim import truth_soil as ts
from wlctl.sim.truth_soil import TruthParams, load_truth_soil, truth_forces
from wlctl.soil import synthetic
from wlctl.soil.beta import InadmissibleGeometry
from wlctl.soil.forces import RHO_MIN, soil_forces
from wlctl.soil.identify import IdentifyOptions, identify
from wlctl.soil.params import PARAM_NAMES

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from fee_fit_to_truth import truth_dig  # noqa: E402

W, B, RHO0 = 1.69, 0.03, 1.0
SOILS = ("gravel", "sand", "dirt")
G = 9.81  # m/s², gravity as the paper takes it (written here, not imported from the code under test)
DIRT = TruthParams(gamma=1700.0, C=1500.0, C_a=700.0, phi=0.49, delta=0.33, k_c=4500.0, k_phi=1.4e6, n=0.75,
                   inertia=1.0, surcharge=0.5)
SAMPLE = {"d": 0.3, "L_t": 0.35, "rho": 1.0, "alpha": 0.785, "W_load": 2000.0}
FEW = settings(deadline=None, max_examples=40)


def cot(x):
    return np.cos(x) / np.sin(x)


@st.composite
def params(draw):
    phi = draw(st.floats(0.0, 0.785))
    delta = draw(st.floats(0.0, 0.785))
    return TruthParams(gamma=draw(st.floats(1200.0, 2500.0)), C=draw(st.floats(0.0, 2500.0)),
                       C_a=draw(st.floats(0.0, 2500.0)), phi=phi, delta=delta, k_c=draw(st.floats(0.0, 1e5)),
                       k_phi=draw(st.floats(0.0, 5e6)), n=draw(st.floats(0.1, 1.5)),
                       inertia=draw(st.floats(0.0, 3.0)), surcharge=draw(st.floats(0.0, 1.0)),
                       surcharge_length=draw(st.floats(0.3, 2.0)))


@st.composite
def samples(draw):
    return {"d": draw(st.floats(0.0, 1.5)), "L_t": draw(st.floats(0.0, 1.0)),
            "rho": draw(st.floats(RHO_MIN, np.pi - RHO_MIN)), "alpha": draw(st.floats(-1.55, 1.55)),
            "W_load": draw(st.floats(0.0, 5e4))}


def admissible(sample, p):
    lo, hi = ts.beta_interval(sample["rho"], sample["alpha"], p.delta, p.phi)
    return sample["rho"] + sample["alpha"] >= ts.RAKE_SLOPE_MIN and hi - lo >= ts.WIDTH_MIN


def wedge_by_balance(beta, sample, v, p):
    """Blade force P on the wedge (N) by solving the wedge's x and z force balances for (P, R) directly."""
    d, l_t, rho, alpha = sample["d"], sample["L_t"], sample["rho"], sample["alpha"]
    s_a = d * math.cos(alpha) / math.sin(rho + alpha)  # |BA|, blade to surface
    t_c = d * math.cos(alpha) / math.sin(beta - alpha)  # |BC|, failure plane to surface
    A = s_a * np.array([-math.cos(rho), math.sin(rho)])
    C = t_c * np.array([math.cos(beta), math.sin(beta)])
    area = 0.5 * abs(A[0] * C[1] - A[1] * C[0])
    q = p.surcharge * sample["W_load"] / (W * p.surcharge_length)  # surcharge pressure on AC, Pa
    weight = p.gamma * G * W * area + q * W * np.linalg.norm(C - A)
    v_wedge = v * math.sin(rho) / math.sin(rho + beta)  # wedge speed along BC (velocity triangle)
    shear = p.C * W * t_c + p.inertia * p.gamma * v * d * W * v_wedge  # cohesion + momentum flux, along -BC
    adhesion = p.C_a * W * l_t  # along -blade on the soil
    u_f = np.array([math.cos(beta), math.sin(beta)])
    u_b = np.array([-math.cos(rho), math.sin(rho)])
    blade_dir = np.array([math.sin(rho + p.delta), math.cos(rho + p.delta)])
    plane_dir = np.array([-math.sin(beta + p.phi), math.cos(beta + p.phi)])
    known = np.array([0.0, -weight]) - shear * u_f - adhesion * u_b
    P, _ = np.linalg.solve(np.column_stack([blade_dir, plane_dir]), -known)
    return P


# --------------------------------------------------------------------------- zero depth, validity


def test_zero_depth_gives_zero_force_even_for_inadmissible_geometry():
    sample = {"d": np.zeros(4), "L_t": np.array([0.0, 0.3, 1.0, 0.2]), "rho": np.array([1.0, 3.1, 0.01, 2.0]),
              "alpha": np.array([0.785, 1.5, -1.5, 0.0]), "W_load": np.array([0.0, 5e3, 1e4, 0.0])}
    out = truth_forces(sample, np.array([0.0, 1.0, 3.0, 0.5]), DIRT, W, B)
    for value in (out.F_T, out.F_N, out.beta, out.P, out.inertia, out.adhesion, out.edge):
        assert np.array_equal(value, np.zeros(4))


def test_scalar_and_array_inputs_give_the_same_forces():
    """One sample takes the float golden section (_minimise_one, the simulator's per-step case), several the array
    one: the same forces."""
    scalar = truth_forces(SAMPLE, 0.5, DIRT, W, B)
    batch = truth_forces({k: np.full(3, v) for k, v in SAMPLE.items()}, np.full(3, 0.5), DIRT, W, B)
    assert np.shape(scalar.F_T) == ()
    np.testing.assert_array_equal(batch.F_T, np.full(3, scalar.F_T))
    np.testing.assert_array_equal(batch.F_N, np.full(3, scalar.F_N))


@FEW
@given(sample=samples(), p=params(), v=st.floats(0.0, 3.0))
def test_no_nan_or_inf_anywhere_in_the_domain(sample, p, v):
    """Admissible samples: finite forces in raise mode; every sample: finite forces in clamp mode."""
    clamped = truth_forces(sample, v, p, W, B, on_inadmissible="clamp")
    for value in (clamped.F_T, clamped.F_N, clamped.beta, clamped.P):
        assert np.isfinite(value)
    assert clamped.F_T >= 0 and clamped.P >= 0
    if sample["d"] > 0 and admissible(sample, p):
        out = truth_forces(sample, v, p, W, B)
        assert np.isfinite(out.F_T) and np.isfinite(out.F_N)
        assert out.F_T == clamped.F_T and out.F_N == clamped.F_N
        lo, hi = ts.beta_interval(sample["rho"], sample["alpha"], p.delta, p.phi)
        assert lo <= out.beta <= hi
    elif sample["d"] > 0:
        with pytest.raises(InadmissibleGeometry):
            truth_forces(sample, v, p, W, B)


@pytest.mark.parametrize(("field", "value"), [("d", np.nan), ("L_t", np.inf), ("rho", -np.inf), ("alpha", np.nan),
                                              ("W_load", np.nan), ("d", -1e-9), ("L_t", -1.0), ("W_load", -1.0),
                                              ("rho", 0.0), ("rho", np.pi), ("alpha", np.pi / 2), ("alpha", -2.0)])
def test_bad_sample_values_are_rejected(field, value):
    why = field if not np.isfinite(value) or field not in ("rho", "alpha") else "must lie in"
    with pytest.raises(ValueError, match=why):
        truth_forces({**SAMPLE, field: value}, 0.5, DIRT, W, B)


@pytest.mark.parametrize("speed", [np.nan, np.inf, -0.1])
def test_bad_speed_is_rejected(speed):
    with pytest.raises(ValueError, match="tip speed"):
        truth_forces(SAMPLE, speed, DIRT, W, B)


def test_the_chord_resolution_needs_the_chord_angle_and_the_bucket_frame_does_not():
    with pytest.raises(ValueError, match='resolve="chord" needs rho0'):
        truth_forces(SAMPLE, 0.5, DIRT, W, B, resolve="chord")
    with pytest.raises(ValueError, match="rho0 must lie in"):
        truth_forces(SAMPLE, 0.5, DIRT, W, B, rho0=4.0)
    assert truth_forces(SAMPLE, 0.5, DIRT, W, B).F_T == truth_forces(SAMPLE, 0.5, DIRT, W, B, rho0=0.7).F_T


@pytest.mark.parametrize("name", [*PARAM_NAMES, "inertia", "surcharge", "surcharge_length"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -1.0])
def test_bad_truth_parameters_are_rejected(name, value):
    with pytest.raises(ValueError, match=name):
        TruthParams(**{**DIRT.as_dict(), name: value})


def test_inadmissible_wedge_raises_unless_clamped():
    steep = {**SAMPLE, "rho": 2.2}  # max(alpha, 0) + rho + delta + phi > pi - 0.12
    with pytest.raises(InadmissibleGeometry, match="no admissible truth wedge"):
        truth_forces(steep, 0.5, DIRT, W, B)
    out = truth_forces(steep, 0.5, DIRT, W, B, on_inadmissible="clamp")
    rho_w, alpha_w = ts.clamp_geometry(2.2, 0.785, DIRT.delta, DIRT.phi)
    ref = truth_forces({**steep, "rho": rho_w, "alpha": alpha_w}, 0.5, DIRT, W, B)
    assert out.P == ref.P and out.beta == ref.beta


# --------------------------------------------------------------------------- the wedge


@pytest.mark.parametrize("beta", [0.3, 0.5, 0.8, 1.1])
@pytest.mark.parametrize("rho", [0.6, 1.0, 1.4])
def test_horizontal_surface_is_mckyes_textbook_form(beta, rho):
    """α = 0, L_t = d/sinρ: P = (γgd²N_γ + C d N_c + C_a d N_a + q d N_q + γv²d N_i)·w with McKyes' cot-forms."""
    p = DIRT
    d, v, w_load = 0.3, 1.2, 3000.0
    sample = {"d": d, "L_t": d / math.sin(rho), "rho": rho, "alpha": 0.0, "W_load": w_load}
    D = math.cos(rho + p.delta) + math.sin(rho + p.delta) * cot(beta + p.phi)
    n_gamma = (cot(rho) + cot(beta)) / (2 * D)
    n_c = (1 + cot(beta) * cot(beta + p.phi)) / D
    n_a = (1 - cot(rho) * cot(beta + p.phi)) / D
    n_i = (math.tan(beta) + cot(beta + p.phi)) / (D * (1 + math.tan(beta) * cot(rho)))
    n_q = (cot(rho) + cot(beta)) / D
    q = p.surcharge * w_load / (W * p.surcharge_length)
    expected = (p.gamma * G * d * d * n_gamma + p.C * d * n_c + p.C_a * d * n_a + q * d * n_q
                + p.inertia * p.gamma * v * v * d * n_i) * W
    total, _ = ts.wedge_terms(beta, d, sample["L_t"], rho, 0.0, w_load, v, p.as_dict(), W)
    assert total == pytest.approx(expected, rel=1e-12)
    lo, hi = ts.beta_interval(rho, 0.0, p.delta, p.phi)
    if lo <= beta <= hi:
        assert truth_forces(sample, v, p, W, B, beta=beta).P == pytest.approx(expected, rel=1e-12)


@FEW
@given(sample=samples(), p=params(), v=st.floats(0.0, 3.0), s=st.floats(0.05, 0.95))
def test_wedge_force_matches_a_direct_force_balance(sample, p, v, s):
    """(T1)–(T4) on the inclined surface against a 2×2 solve of the wedge's force balance at any admissible β."""
    assume(sample["d"] > 0.01 and admissible(sample, p))
    lo, hi = ts.beta_interval(sample["rho"], sample["alpha"], p.delta, p.phi)
    beta = lo + s * (hi - lo)
    total, _ = ts.wedge_terms(beta, sample["d"], sample["L_t"], sample["rho"], sample["alpha"], sample["W_load"], v,
                              p.as_dict(), W)
    ref = wedge_by_balance(beta, sample, v, p)
    assert total == pytest.approx(ref, rel=1e-9, abs=1e-9 * (abs(ref) + 1.0))


def brute_force_min(sample, v, p, points=20001):
    lo, hi = ts.beta_interval(sample["rho"], sample["alpha"], p.delta, p.phi)
    grid = np.linspace(lo, hi, points)
    values = ts.wedge_terms(grid, sample["d"], sample["L_t"], sample["rho"], sample["alpha"], sample["W_load"], v,
                            p.as_dict(), W)[0]
    k = int(np.argmin(values))
    return grid[k], values[k]


@FEW
@given(sample=samples(), p=params(), v=st.floats(0.0, 3.0))
def test_beta_minimises_the_total_force(sample, p, v):
    assume(sample["d"] > 0.01 and admissible(sample, p))
    out = truth_forces(sample, v, p, W, B)
    beta_ref, f_ref = brute_force_min(sample, v, p)
    f = ts.wedge_terms(out.beta, sample["d"], sample["L_t"], sample["rho"], sample["alpha"], sample["W_load"], v,
                       p.as_dict(), W)[0]
    assert f <= f_ref + 1e-9 * abs(f_ref) + 1e-9  # no grid point beats the search
    assert out.P == pytest.approx(max(f, 0.0), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("alpha", [0.0, 0.4, 0.785])
def test_beta_matches_the_brute_force_angle_on_the_reference_soils(alpha):
    for name in SOILS:
        p = load_truth_soil(name).params
        sample = {**SAMPLE, "alpha": alpha}
        out = truth_forces(sample, 0.8, p, W, B)
        beta_ref, _ = brute_force_min(sample, 0.8, p, points=200001)
        assert out.beta == pytest.approx(beta_ref, abs=2e-5)
        assert out.beta > alpha  # the failure plane is steeper than the pile face


def test_chord_resolution_is_the_projection_of_the_blade_force_on_T_and_N():
    """F^T = −F_soil·T, F^N = −F_soil·N (docs/model.md) with the soil's force on the chord blade and the edge."""
    for rho in (0.4, 0.7, 1.0):
        sample = {**SAMPLE, "rho": rho}
        out = truth_forces(sample, 0.5, DIRT, W, B, rho0=RHO0, resolve="chord")
        tilt = RHO0 - rho
        T = np.array([math.cos(tilt), math.sin(tilt)])
        N = np.array([-math.sin(tilt), math.cos(tilt)])
        f_soil = (-out.P * np.array([math.sin(rho + DIRT.delta), math.cos(rho + DIRT.delta)])
                  + out.adhesion * np.array([-math.cos(rho), math.sin(rho)]) - out.edge * T)
        assert out.F_T == pytest.approx(-f_soil @ T, rel=1e-12)
        assert out.F_N == pytest.approx(-f_soil @ N, rel=1e-12)
        fee = truth_forces(sample, 0.5, DIRT, W, B, resolve="fee_frame")
        assert fee.F_N == pytest.approx(out.P * math.cos(DIRT.delta), rel=1e-12)


# --------------------------------------------------------------------------- inertia


def test_inertial_term_vanishes_at_zero_speed():
    still = truth_forces(SAMPLE, 0.0, DIRT, W, B)
    no_inertia = truth_forces(SAMPLE, 2.0, TruthParams(**{**DIRT.as_dict(), "inertia": 0.0}), W, B)
    assert still.inertia == 0.0
    assert still.F_T == no_inertia.F_T and still.F_N == no_inertia.F_N


def test_inertial_term_grows_as_speed_squared():
    beta = truth_forces(SAMPLE, 0.0, DIRT, W, B).beta
    base = truth_forces(SAMPLE, 0.0, DIRT, W, B, beta=beta).P
    rise = [truth_forces(SAMPLE, v, DIRT, W, B, beta=beta).P - base for v in (0.5, 1.0, 2.0, 3.0)]
    shares = [truth_forces(SAMPLE, v, DIRT, W, B, beta=beta).inertia for v in (0.5, 1.0, 2.0, 3.0)]
    np.testing.assert_allclose(np.array(rise) / rise[0], [1, 4, 16, 36], rtol=1e-9)  # fixed β: exactly ∝ v²
    np.testing.assert_allclose(shares, rise, rtol=1e-9)
    # β re-minimised: h(v) = min_β [f(β) + v²·g(β)] is increasing and concave in v²
    h = np.array([truth_forces(SAMPLE, v, DIRT, W, B).P for v in (0.0, 1.0, 2.0, 3.0)])
    assert np.all(np.diff(h) > 0)
    assert h[2] - h[0] <= 4 * (h[1] - h[0]) * (1 + 1e-9)
    assert h[2] - h[0] >= 0.8 * 4 * (h[1] - h[0])  # close to v² over the loader's speed range


# --------------------------------------------------------------------------- soils and variability


@pytest.mark.parametrize("name", SOILS)
def test_truth_soils_are_near_but_not_equal_to_the_controller_soils(name):
    truth = load_truth_soil(name)
    nominal, env = load_soil(name)
    assert (truth.env.w, truth.env.b, truth.env.alpha) == (env.w, env.b, env.alpha)
    fee = truth.params.fee_part().as_dict()
    differ = 0
    for key, value in nominal.as_dict().items():
        if value == 0:
            assert fee[key] == 0, key
        else:
            assert abs(fee[key] / value - 1) <= 0.25, key
        differ += fee[key] != value
    assert differ >= 3
    assert set(truth.rel_std) == set(ts.TRUTH_NAMES)


def test_sample_dig_is_seeded():
    soil = load_truth_soil("dirt")
    a = soil.sample_dig(np.random.default_rng(7))
    b = soil.sample_dig(np.random.default_rng(7))
    c = soil.sample_dig(np.random.default_rng(8))
    assert a == b
    assert a != c and a.params != soil.params
    for name in ts.TRUTH_NAMES:
        assert getattr(a.params, name) != getattr(c.params, name) or soil.rel_std[name] == 0
    sand = load_truth_soil("sand").sample_dig(np.random.default_rng(1))
    assert sand.params.C == 0 and sand.params.C_a == 0  # zero stays zero
    with pytest.raises(TypeError):
        soil.sample_dig(7)


def test_sample_dig_spread_matches_the_documented_relative_std():
    soil = load_truth_soil("dirt")
    rng = np.random.default_rng(0)
    draws = np.array([[getattr(soil.sample_dig(rng).params, n) for n in ("gamma", "C", "k_phi")] for _ in range(2000)])
    nominal = np.array([soil.params.gamma, soil.params.C, soil.params.k_phi])
    spread = np.std(np.log(draws / nominal), axis=0)
    np.testing.assert_allclose(spread, [soil.rel_std["gamma"], soil.rel_std["C"], soil.rel_std["k_phi"]], rtol=0.08)


#: Per-dig truth soils of a very variable sand (σ = 1 for every parameter), printed as repr: some of them are clipped.
_VARIABLE_SAND = """
import dataclasses
import numpy as np
from wlctl.sim.truth_soil import TRUTH_NAMES, load_truth_soil
sand = load_truth_soil("sand")
sand = dataclasses.replace(sand, rel_std=dict.fromkeys(TRUTH_NAMES, 1.0))
rng = np.random.default_rng(3)
print(repr([sand.sample_dig(rng).params.as_dict() for _ in range(20)]))
"""


def test_the_identification_bounds_do_not_change_the_truth():
    """The truth soil's per-dig variation is clipped to limits of its own, not to the controller's identification
    bounds: with BOUNDS widened (twice as wide each way) before anything is imported, in a fresh interpreter, the
    per-dig soils are the same to the bit.  The draws do reach the limits, so limits taken from BOUNDS would show."""
    widen = ("from wlctl.soil import params\n"
             "params.BOUNDS.update({k: (lo / 2, hi * 2) for k, (lo, hi) in params.BOUNDS.items()})\n")
    runs = [subprocess.run([sys.executable, "-c", prefix + _VARIABLE_SAND], capture_output=True, text=True, check=True)
            for prefix in ("", widen)]
    assert runs[0].stdout == runs[1].stdout
    soils = ast.literal_eval(runs[0].stdout)
    clipped = {name for soil in soils for name, value in soil.items() if value in ts.LIMITS[name]}
    assert {"gamma", "phi", "delta"} <= clipped


# --------------------------------------------------------------------------- the gap to the controller's FEE


@pytest.mark.parametrize("name", SOILS)
def test_truth_differs_from_the_controller_fee_by_a_documented_amount(name):
    """Along REFERENCE_PATH the truth and the controller's FEE (its own soil file, default β rule) differ by at
    least 3 % (F^T) and 30 % (F^N) of the truth channel peak (RMS); measured 4-24 % and 37-48 %."""
    truth = load_truth_soil(name)
    record = truth_dig(synthetic.REFERENCE_PATH, truth, 200)
    nominal, env = load_soil(name)
    f_t, f_n = soil_forces(record.sample, nominal, env.w, env.b)
    rel_t = np.sqrt(np.mean((f_t - record.F_T) ** 2)) / np.max(np.abs(record.F_T))
    rel_n = np.sqrt(np.mean((f_n - record.F_N) ** 2)) / np.max(np.abs(record.F_N))
    assert rel_t >= 0.03 and rel_n >= 0.3


@pytest.mark.parametrize("name", SOILS)
def test_even_the_best_fit_fee_misses_the_truth(name):
    """Identified on the noise-free truth dig (stages 1-4), the FEE's F^N still misses by >= 10 % of peak (RMS)
    and F^T by >= 0.3 %; tools/fee_fit_to_truth.py prints the full table (17-24 % and 0.6-1.3 % with 8 starts)."""
    truth = load_truth_soil(name)
    record = truth_dig(synthetic.REFERENCE_PATH, truth, 200)
    nominal, env = load_soil(name)
    result = identify(record, env.w, env.b, nominal, IdentifyOptions(starts=2, seed=0))
    assert result.nrmse["F_N"] >= 0.1
    assert result.nrmse["F_T"] >= 0.003
