"""Tests of the perching trajectory optimiser (eq. 46-50, sec. 5.4) and the reference file."""
import contextlib
import dataclasses
import io
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from bee_common.schema import override
from bee_ilc import make_trajectory, model2d, trajectory as tr
from bee_ilc.ilc_state import sha256_file

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "trajectory.yaml"
COMMITTED = ROOT / "config" / "perch_reference.npz"


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """Run the command once from the committed config; returns (stdout, reference, path)."""
    out = tmp_path_factory.mktemp("ref") / "perch_reference.npz"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = make_trajectory.main(["--config", str(CONFIG), "--output", str(out)])
    assert code == 0
    return buf.getvalue(), tr.load_reference(str(out)), out


@pytest.fixture(scope="module")
def coarse():
    """A 1 ms grid version for derivative checks (cheap)."""
    cfg = make_trajectory.load_config(str(CONFIG))
    basis = tr.InputBasis(override(cfg.poly, dt_s=1e-3), cfg.model)
    return cfg, basis, tr.fit_hand_design(basis, cfg.hand)


def test_optimised_trajectory_reproduces_section_5_4(generated):
    _, ref, _ = generated
    s = tr.summarise(ref.state2d)
    assert abs(s["length_m"] - 0.114) <= 0.005               # "11.4 cm long"
    assert math.degrees(s["terminal_tilt_rad"]) >= 80.0      # "close to 90 deg"
    assert s["terminal_x_velocity_mps"] > 0.0                # terminal velocity turned positive
    hand = ref.meta["hand_design_summary"]
    assert hand["terminal_x_velocity_mps"] < 0.0             # the hand design's is negative (sec. 5.4)
    assert abs(hand["length_m"] - 0.12) <= 0.01              # "target distance near 12 cm"
    assert ref.meta["cost_final"] < ref.meta["cost_initial"]
    # first tilt negative (k towards the wall, +I), as docs/conventions.md predicts
    assert ref.tilt_rad.min() < -0.1 and np.argmin(ref.tilt_rad) < np.argmax(ref.tilt_rad)
    assert ref.u_ff[:, 0].min() > 0.0                        # thrust command stays positive


def test_command_output_shows_hand_and_optimised_values(generated):
    text, ref, _ = generated
    lines = {ln.split()[0]: ln for ln in text.splitlines() if ln.split()}
    assert "terminal X velocity -" in lines["hand"]
    assert "terminal X velocity +" in lines["optimised"]
    assert f"{100 * ref.state2d[-1, 0]:.2f} cm" in lines["optimised"]


# What "the same trajectory" means physically, per array (absolute, SI): a micrometre of position, a
# microradian of tilt, a mm/s of velocity, a mm/s^2 of acceleration/thrust (mocap noise is ~0.1 mm, the
# tracking error ~mm). The derivatives above acceleration scale with the trajectory's fastest time constant
# (1/gamma = 6.7 ms from config/trajectory.yaml): 1 mm/s^2 / 6.7 ms ~ 0.15 m/s^3, once more ~ 25 m/s^4, rounded
# down. The optimiser's output on another CPU / BLAS / thread count differs from the committed file by ~1e-12
# (20 of 19503 accel elements by 2.6e-12 m/s^2 were seen), eight orders of magnitude below these.
_X, _V, _A, _TH = 1e-6, 1e-3, 1e-3, 1e-6
SAME_TRAJECTORY_ATOL = {
    "t_s": 1e-9,
    "position_m": _X, "velocity_mps": _V, "accel_mps2": _A, "jerk_mps3": 0.1, "snap_mps4": 10.0,
    "tilt_rad": _TH,
    "u_ff": np.array([_A, 1e-3]),                                    # thrust m/s^2, tau_bar rad/s^2
    "state2d": np.array([_X, _V, _X, _V, _TH, 1e-3, _A]),            # x, xd, z, zd, theta, theta_d, Gamma
}


def assert_same_trajectory(a, b) -> None:
    """Equal within SAME_TRAJECTORY_ATOL (no relative part: the bounds are physical, not numerical)."""
    assert set(SAME_TRAJECTORY_ATOL) == set(tr.REFERENCE_ARRAYS)
    for k in tr.REFERENCE_ARRAYS:
        x, y = np.asarray(getattr(a, k)), np.asarray(getattr(b, k))
        assert x.shape == y.shape, (k, x.shape, y.shape)
        err = np.abs(x - y)
        bad = ~(err <= SAME_TRAJECTORY_ATOL[k])                      # NaN counts as different
        assert not bad.any(), f"{k}: {int(bad.sum())} elements differ, worst {np.nanmax(err):.3g}"


def test_committed_reference_is_reproducible_from_config(generated):
    _, ref, path = generated
    committed = tr.load_reference(str(COMMITTED))
    assert_same_trajectory(committed, ref)
    assert committed.meta["cost"] == ref.meta["cost"]                # config values, exact
    assert committed.meta["poly"] == ref.meta["poly"]


def test_same_trajectory_tolerates_rounding_across_machines_not_physics():
    """The comparison above passes another machine's rounding and fails a physical difference."""
    committed = tr.load_reference(str(COMMITTED))

    def perturbed(k: str, delta: float, n: int = 20):
        arr = np.array(getattr(committed, k), dtype=float)
        flat = arr.reshape(-1)
        idx = np.linspace(0, flat.size - 1, n).astype(int)
        flat[idx] += delta
        return dataclasses.replace(committed, **{k: arr})

    for k in tr.REFERENCE_ARRAYS:                                    # what was seen: 2.6e-12 on 20 elements
        assert_same_trajectory(committed, perturbed(k, 2.6e-12 * max(1.0, np.abs(getattr(committed, k)).max())))
    for k, delta in (("position_m", 5e-6), ("accel_mps2", 5e-3), ("state2d", 1e-2), ("tilt_rad", 1e-4)):
        with pytest.raises(AssertionError, match=k):
            assert_same_trajectory(committed, perturbed(k, delta))
    with pytest.raises(AssertionError, match="u_ff"):
        assert_same_trajectory(committed, perturbed("u_ff", float("nan"), 1))


def test_reference_file_layout_and_start_at_hover(generated):
    _, ref, path = generated
    with np.load(path, allow_pickle=False) as z:
        assert sorted(z.files) == sorted(tr.REFERENCE_ARRAYS + ("meta",))
        meta = json.loads(str(z["meta"]))
    for key in ("xi_per_s", "gamma_per_s", "g_mps2", "cost", "optimiser", "generator_version"):
        assert key in meta
    n = ref.t_s.size
    assert n == 6501 and ref.t_s[-1] == pytest.approx(0.65)
    np.testing.assert_allclose(np.diff(ref.t_s), 1e-4, rtol=1e-9)
    for k in ("position_m", "velocity_mps", "accel_mps2", "jerk_mps3", "snap_mps4"):
        arr = getattr(ref, k)
        assert np.all(arr[:, 1] == 0.0)                      # Y = 0
        # b_0 = 0: X derivatives up to snap vanish at the start (sec. 4.2); a_0 = sqrt(g), a_1 = 0:
        # Z starts at the hover equilibrium up to jerk (Z snap = Gamma_ddot(0) is free)
        np.testing.assert_allclose(arr[0, 0], 0.0, atol=1e-9, err_msg=k)
        if k != "snap_mps4":
            np.testing.assert_allclose(arr[0, 2], 0.0, atol=1e-9, err_msg=k)
    np.testing.assert_allclose(ref.u_ff[0], [meta["g_mps2"], 0.0], atol=1e-9)
    np.testing.assert_array_equal(ref.tilt_rad, ref.state2d[:, 4])
    assert len(meta["b_i_monomial_si"]) == 13 and meta["b_i_monomial_si"][0] == 0.0
    assert len(meta["a_i_monomial_si"]) == 9


def test_derivatives_to_snap_are_consistent(generated):
    _, ref, _ = generated
    dt = ref.t_s[1] - ref.t_s[0]
    pairs = [("position_m", "velocity_mps"), ("velocity_mps", "accel_mps2"),
             ("accel_mps2", "jerk_mps3"), ("jerk_mps3", "snap_mps4")]
    for lo, hi in pairs:
        num = np.gradient(getattr(ref, lo), dt, axis=0)[2:-2]
        ana = getattr(ref, hi)[2:-2]
        scale = np.abs(ana).max()
        assert np.abs(num - ana).max() <= 2e-3 * scale, (lo, hi)


def test_monomial_coefficients_reproduce_the_inputs(generated):
    _, ref, _ = generated
    a = np.polynomial.Polynomial(ref.meta["a_i_monomial_si"])
    b = np.polynomial.Polynomial(ref.meta["b_i_monomial_si"])
    t = ref.t_s[::50]
    gam = a(t) ** 2                                          # eq. 47
    np.testing.assert_allclose(ref.state2d[::50, 6], gam, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(ref.u_ff[::50, 1], gam * b(t), rtol=1e-6, atol=1e-5)


def test_feedforward_drives_the_model_along_the_reference(coarse):
    """RK4 of eq. 45 driven by the analytic U = [T, tau_bar] reproduces the quadrature rollout."""
    cfg, _, alpha = coarse
    basis = tr.InputBasis(cfg.poly, cfg.model)                          # the 1e-4 s grid
    r = tr.rollout(basis, alpha)
    xs = model2d.simulate_rk4(r.state[0], basis.t_s, tr.input_functions(basis, alpha), cfg.model)
    assert np.abs(xs[:, [0, 2]] - r.state[:, [0, 2]]).max() < 1e-5      # m
    assert np.abs(xs[:, 4] - r.state[:, 4]).max() < 1e-4                 # rad
    np.testing.assert_allclose(xs[:, 6], r.state[:, 6], rtol=1e-7)      # Gamma follows eq. 47 via T


def test_rtrl_gradient_matches_finite_differences(coarse):
    cfg, basis, alpha = coarse
    dt = basis.poly.dt_s
    j, g, h = tr.cost(tr.rollout(basis, alpha), cfg.cost, dt)
    for i in (0, basis.n_a - 1, basis.n_a, basis.n_params - 1):
        e = np.zeros_like(alpha)
        e[i] = 1e-6
        jp = tr.cost(tr.rollout(basis, alpha + e), cfg.cost, dt, False)[0]
        jm = tr.cost(tr.rollout(basis, alpha - e), cfg.cost, dt, False)[0]
        assert g[i] == pytest.approx((jp - jm) / 2e-6, rel=1e-5, abs=1e-8)
    np.testing.assert_allclose(h, h.T, rtol=1e-12, atol=1e-12)
    assert np.linalg.eigvalsh(h).min() > -1e-9 * np.abs(h).max()      # Gauss-Newton: PSD


def test_optimiser_never_increases_cost(coarse):
    cfg, basis, alpha = coarse
    res = tr.optimise(basis, alpha, cfg.cost, override(cfg.optimiser, iterations=15))
    hist = np.array(res.cost_history)
    assert np.all(np.diff(hist) < 0.0) and res.steps_accepted == hist.size - 1


def test_save_is_byte_reproducible(generated, tmp_path):
    _, ref, path = generated
    d1 = tr.save_reference(str(tmp_path / "a.npz"), ref)
    d2 = tr.save_reference(str(tmp_path / "b.npz"), ref)
    assert d1 == d2 == sha256_file(str(tmp_path / "a.npz"))
    assert os.listdir(tmp_path) and all(not f.endswith(".tmp") for f in os.listdir(tmp_path))


def test_config_rejects_unknown_keys_and_bad_ranges():
    with pytest.raises(ValueError, match="cost.bogus"):
        tr.TrajectoryConfig.from_mapping({"cost": {"bogus": 1.0}})
    with pytest.raises(ValueError, match="poly.dt_s"):
        tr.TrajectoryConfig.from_mapping({"poly": {"dt_s": -1.0}})
    with pytest.raises(ValueError, match="group"):
        tr.TrajectoryConfig.from_mapping({"costs": {}})
