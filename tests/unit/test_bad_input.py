"""Bad input into the estimator and the mapper (issue 10, section 3): each kind refused or bounded and
counted by its own name; nothing non-finite and nothing beyond the limits reaches the drive."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bee_control.estimator import StateEstimator
from bee_control.mapper import DriveMapper, MapperParams

T = 0.002                      # mocap period
HOVER = ((0.0, 0.0, 0.08), (0.0, 0.0, 0.0, 1.0))


def _warm(est: StateEstimator, t_end: float = 0.2) -> float:
    k = 0
    while k * T <= t_end + 1e-12:
        assert est.update_mocap(k * T, *HOVER)
        k += 1
    return (k - 1) * T


# (name, sample(t_last) -> (stamp, position, quaternion), counter that must count it)
BAD_SAMPLES = [
    ("NaN position", lambda t: (t + T, (math.nan, 0.0, 0.08), HOVER[1]), "rejected_nonfinite"),
    ("inf position", lambda t: (t + T, (0.0, -math.inf, 0.08), HOVER[1]), "rejected_nonfinite"),
    ("NaN quaternion", lambda t: (t + T, HOVER[0], (math.nan, 0.0, 0.0, 1.0)), "rejected_nonfinite"),
    ("NaN stamp", lambda t: (math.nan, *HOVER), "rejected_nonfinite"),
    ("inf stamp", lambda t: (math.inf, *HOVER), "rejected_nonfinite"),
    ("short position", lambda t: (t + T, (0.0, 0.0), HOVER[1]), "rejected_nonfinite"),
    ("zero-norm quaternion", lambda t: (t + T, HOVER[0], (0.0, 0.0, 0.0, 0.0)), "rejected_quat_norm"),
    ("norm-2 quaternion", lambda t: (t + T, HOVER[0], (0.0, 0.0, 0.0, 2.0)), "rejected_quat_norm"),
    ("out-of-order stamp", lambda t: (t - T, *HOVER), "rejected_stamp_back"),
    ("duplicate stamp", lambda t: (t, *HOVER), "rejected_stamp_repeat"),
    ("5 cm mocap jump", lambda t: (t + T, (0.05, 0.0, 0.08), HOVER[1]), "rejected_outlier"),
]
COUNTERS = ("rejected_nonfinite", "rejected_quat_norm", "rejected_stamp_back", "rejected_stamp_repeat",
            "rejected_outlier")


@pytest.mark.parametrize("name, sample, counter", BAD_SAMPLES, ids=[b[0] for b in BAD_SAMPLES])
def test_each_bad_mocap_sample_is_refused_and_counted_by_kind(name, sample, counter):
    est = StateEstimator()
    t = _warm(est)
    before = est.estimate(t + 1e-4)
    assert est.update_mocap(*sample(t)) is False
    s = est.stats.to_dict()
    assert {c: s[c] for c in COUNTERS} == {c: int(c == counter) for c in COUNTERS}
    if counter != "rejected_outlier":
        assert s["rejected_invalid"] == 1
    after = est.estimate(t + 1e-4)
    assert after == before                                   # refused: no effect on the state
    assert all(math.isfinite(v) for v in (*after.position_m, *after.velocity_mps, *after.quat_xyzw))


def test_a_5cm_jump_that_persists_is_reacquired_and_stays_finite():
    est = StateEstimator()
    t = _warm(est)
    n = est.params.max_consecutive_rejects
    res = [est.update_mocap(t + (k + 1) * T, (0.05, 0.0, 0.08), HOVER[1]) for k in range(n)]
    assert res == [False] * (n - 1) + [True]
    s = est.stats
    assert (s.rejected_outlier, s.reacquired) == (n, 1)
    e = est.estimate(t + n * T)
    assert e.position_m[0] == pytest.approx(0.05) and all(math.isfinite(v) for v in e.velocity_mps)


def _extreme(rng: np.random.Generator, n: int) -> list[float]:
    """Commands from a broken controller: NaN, +-inf, huge, negative, tiny and normal values mixed."""
    pool = np.array([math.nan, math.inf, -math.inf, 1e300, -1e300, 1.0, -1.0, 0.0, 1e-3, 2e-3, -1e-3, 1e-6,
                     -1e-6, 5e-7, 1e-12])
    return rng.choice(pool, n) * rng.choice([1.0, 0.5, 2.0], n)


@pytest.mark.parametrize("seed", range(6))
def test_no_command_drives_the_actuators_beyond_their_limits_or_to_nan(seed):
    """Property test: whatever the wrench, every voltage is finite, inside [0, rail], moves at most the
    slew limit per sample, and amplitude / bias / split stay within their limits; non-finite samples are
    counted."""
    mp = MapperParams()
    m = DriveMapper(mp)
    rng = np.random.default_rng(seed)
    prev = (mp.v_mid_v, mp.v_mid_v)
    n_nonfinite = n_absurd = 0
    for k in range(30):
        n = 40
        arr = np.array([_extreme(rng, n) for _ in range(4)])
        # numpy floats (overflow -> inf / NaN) for even seeds, Python floats as rclpy gives (overflow raises)
        cmd = list(arr) if seed % 2 == 0 else arr.tolist()
        bad = ~np.isfinite(arr.sum(axis=0))
        n_nonfinite += int(bad.sum())
        n_absurd += int((~bad & (np.abs(arr) > 1.0).any(axis=0)).sum())    # 1 N / 1 N m: 1000x the robot
        b = m.map_block(k * n * 1e-4, 1e-4, *cmd)
        v = np.array([b.v_left_v, b.v_right_v])
        assert np.isfinite(v).all() and np.isfinite(b.carrier_phase_rad).all()
        assert (v >= 0.0).all() and (v <= mp.v_rail_v).all()
        steps = np.diff(np.concatenate([np.array(prev)[:, None], v], axis=1), axis=1)
        assert np.abs(steps).max() <= mp.slew_limit_v_per_sample * (1 + 1e-12)
        prev = (b.v_left_v[-1], b.v_right_v[-1])
        assert max(b.amp_left_v + b.amp_right_v) <= mp.max_amplitude_v
        assert max(abs(x) for x in b.bias_v) <= mp.max_bias_v and max(abs(x) for x in b.split) <= mp.max_split
    # every non-finite command counted; absurd finite ones are too where the inverse overflowed
    assert 0 < n_nonfinite <= m.flag_counts["nonfinite"] <= n_nonfinite + n_absurd
