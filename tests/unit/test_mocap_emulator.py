"""bee_sim.mocap_emulator: rate, noise, latency, dropouts, outliers, seeding, quaternion sign."""
import dataclasses
import math

import numpy as np
import pytest

from bee_common.schema import from_mapping
from bee_sim.mocap_emulator import MocapEmulator, MocapParams

CLEAN = MocapParams(dropout_prob=0.0, near_wall_loss_prob=0.0, outlier_prob=0.0)
POS = (0.01, -0.02, 0.08)
QUAT = (0.1, -0.2, 0.05, math.sqrt(1 - 0.01 - 0.04 - 0.0025))


def run(params, seed=0, duration_s=10.0, near_wall=False, every_s=None, pose=None):
    """Call capture on the frame grid (or every ``every_s``) for ``duration_s``; (emulator, samples)."""
    emu = MocapEmulator(params, np.random.default_rng(0))
    emu.reseed(seed)
    step = every_s or params.period_s
    out = []
    for k in range(int(round(duration_s / step))):
        t = k * step
        p, q = pose(t) if pose else (POS, QUAT)
        s = emu.capture(t, p, q, near_wall)
        if s is not None:
            out.append(s)
    return emu, out


def rotvec_error(q, q_true):
    """Rotation vector of q_true^-1 q (small angles), rad."""
    x0, y0, z0, w0 = q_true
    x, y, z, w = q
    # conj(q_true) * q
    ex = w0 * x - x0 * w - y0 * z + z0 * y
    ey = w0 * y + x0 * z - y0 * w - z0 * x
    ez = w0 * z - x0 * y + y0 * x - z0 * w
    ew = w0 * w + x0 * x + y0 * y + z0 * z
    return 2.0 * np.sign(ew) * np.array([ex, ey, ez])


def test_rate_latency_and_noise_statistics():
    emu, s = run(CLEAN)
    assert len(s) == 5000 and emu.frames == 5000 and emu.dropped == 0       # 500 Hz for 10 s
    cap = np.array([x.capture_time_s for x in s])
    np.testing.assert_allclose(np.diff(cap), 2e-3, atol=1e-12)
    assert all(x.delivery_time_s - x.capture_time_s == pytest.approx(2e-3, abs=1e-15) for x in s)
    err = np.array([x.position_m for x in s]) - POS
    np.testing.assert_allclose(err.std(axis=0), CLEAN.position_noise_m, rtol=0.1)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=5 * CLEAN.position_noise_m / math.sqrt(5000))
    rot = np.array([rotvec_error(x.quat_xyzw, QUAT) for x in s])
    np.testing.assert_allclose(rot.std(axis=0), CLEAN.orientation_noise_rad, rtol=0.1)
    assert all(abs(np.linalg.norm(x.quat_xyzw) - 1.0) < 1e-12 for x in s)
    assert not any(x.outlier for x in s)


def test_polling_every_plant_step_gives_the_same_grid():
    _, s = run(CLEAN, duration_s=1.0, every_s=1e-4)
    cap = np.array([x.capture_time_s for x in s])
    assert len(s) == 500
    np.testing.assert_allclose(cap, 2e-3 * np.arange(500), atol=1e-9)


def test_dropout_rate_and_bursts():
    # isolated losses: 5 % of 5000 frames; binomial-like std ~3 %-points of the rate -> tolerance 20 %
    iso = dataclasses.replace(CLEAN, dropout_prob=0.05, dropout_burst_frames=1.0)
    emu, s = run(iso)
    assert emu.dropped / emu.frames == pytest.approx(0.05, rel=0.2)
    assert len(s) == emu.frames - emu.dropped
    # bursts of mean length 4 over 60 s (30000 frames, ~375 bursts): rate and length within 20 %
    burst = dataclasses.replace(CLEAN, dropout_prob=0.05, dropout_burst_frames=4.0)
    emu, s = run(burst, duration_s=60.0)
    assert emu.dropped / emu.frames == pytest.approx(0.05, rel=0.2)
    gaps = np.round(np.diff([x.capture_time_s for x in s]) / 2e-3).astype(int) - 1
    gaps = gaps[gaps > 0]
    assert gaps.mean() == pytest.approx(4.0, rel=0.2)
    # near the wall: extra independent loss probability q on top of p
    near = dataclasses.replace(iso, near_wall_loss_prob=0.3)
    emu, _ = run(near, near_wall=True)
    assert emu.dropped / emu.frames == pytest.approx(0.05 + 0.95 * 0.3, rel=0.1)


def test_outliers_are_rare_and_large():
    p = dataclasses.replace(CLEAN, outlier_prob=0.01, outlier_size_m=0.01)
    _, s = run(p, duration_s=20.0)
    flagged = [x for x in s if x.outlier]
    assert len(flagged) / len(s) == pytest.approx(0.01, rel=0.3)
    jumps = [math.dist(x.position_m, POS) for x in flagged]
    assert min(jumps) > 0.009 and max(jumps) < 0.0111
    assert max(math.dist(x.position_m, POS) for x in s if not x.outlier) < 0.002


def test_same_seed_same_samples_different_seed_different_samples():
    p = MocapParams()
    _, a = run(p, seed=11, duration_s=2.0)
    _, b = run(p, seed=11, duration_s=2.0)
    _, c = run(p, seed=12, duration_s=2.0)
    assert a == b
    assert a != c and len({x.position_m for x in a} & {x.position_m for x in c}) == 0


def test_quaternion_sign_is_continuous_through_a_tumble():
    # The true attitude turns 3 full turns about a tilted axis; its xyzw input is given with
    # arbitrary signs. Delivered samples must stay in one hemisphere frame to frame.
    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])

    def pose(t):
        ang = 2 * math.pi * 3 * t
        q = np.append(axis * math.sin(ang / 2), math.cos(ang / 2))
        return POS, tuple(q * (-1 if int(t * 1000) % 3 == 0 else 1))

    _, s = run(MocapParams(), duration_s=1.0, pose=pose)
    q = np.array([x.quat_xyzw for x in s])
    assert q[0][3] >= 0.0
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0.9)
    assert np.any(q[:, 3] < -0.5)  # continuity, not w >= 0: it passes through w < 0


def test_parameters_are_validated():
    with pytest.raises(ValueError, match="mocap.dropout_prob"):
        from_mapping(MocapParams, {"dropout_prob": 1.5}, prefix="mocap.")
    with pytest.raises(ValueError, match="dropout_prob"):
        MocapParams(dropout_prob=0.9, dropout_burst_frames=2.0).validate()
    with pytest.raises(ValueError, match="position_m"):
        MocapEmulator(CLEAN, np.random.default_rng(0)).capture(0.0, (0.0, 0.0), QUAT, False)


def test_mocap_yaml_is_complete_and_matches_the_defaults():
    import pathlib

    import yaml
    path = pathlib.Path(__file__).resolve().parents[2] / "config" / "mocap.yaml"
    group = yaml.safe_load(path.read_text())["mocap_emulator"]["ros__parameters"]["mocap"]
    p = from_mapping(MocapParams, group, prefix="mocap.", require_all=True)
    assert p == MocapParams()
    assert all(isinstance(v, float) for v in group.values())  # every MocapParams field is a float
