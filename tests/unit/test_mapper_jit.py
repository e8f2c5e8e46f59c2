"""Drive mapper: the compiled kernels (bee_common.jit, numba) and the interpreted source agree.

One process maps a realistic command sequence in this process's mode (compiled unless BEE_JIT=0), a
subprocess maps the same sequence in the other mode; the two records are compared. The sequence is a
1 s flight-like command (hover thrust, smooth roll/pitch/yaw torques with noise) in real-time blocks of
10-20 samples, with episodes that drive every limit: thrust beyond the rail and the amplitude limit,
pitch beyond the bias limit, yaw beyond the split limit, roll beyond what the thrust allows, negative
thrust, NaN / inf / 1e300 commands, tight slew limits, and watchdog ramp-down blocks in between.

Tolerance: both paths run the same IEEE-754 double operations in the same order (no fastmath: no
reassociation, no contraction into FMA); the only possible differences are the libm routines behind
sin/cos (<= 1 ulp each, ~20 per sample). Each sample's inverse is a contraction warm-started from the
previous one and the slew limiter only carries the last voltage, so such differences do not grow
along the sequence: a 1e-12 relative bound (some 1e3 ulps of the ~1e-15 a sample could differ) with
absolute floors of 1e-12 of each quantity's range (the 300 V rail, the split's 1, 2 pi of phase).
Limit flags, hit counts and per-limit counters must be identical (no command of the sequence sits on
a limit threshold to within 1e-12).
"""
from __future__ import annotations

import math
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bee_common import jit
from bee_common.schema import override
from bee_control.mapper import LIMIT_NAMES, LIMIT_NONFINITE, DriveMapper, MapperParams

DT = 1e-4
N_SAMPLES = 10000   # 1 s at 10 kHz
FIELDS = ("v_left_v", "v_right_v", "carrier_phase_rad", "amp_left_v", "amp_right_v", "bias_v", "split")
ODD = dict(stroke_offset_rad=[0.04, -0.02], drag_asymmetry=[0.02, -0.01],
           thrust_misalignment_rad=[0.05, -0.03], gain_rad_per_v=[2.85e-3, 2.75e-3],
           resonance_hz=[119.0, 121.5], damping_ratio=[0.2, 0.21], lag_s=[5e-5, 0.0],
           trim_torque_n_m=[1e-8, -2e-8, 3e-9], trim_amp_diff_v=1.0, trim_bias_v=0.5, trim_split=0.01,
           solver_sweeps=2)
TIGHT = dict(max_amplitude_v=130.0, max_bias_v=5.0, max_split=0.1, slew_limit_v_per_sample=8.0)
CASES = (("nominal", {}, 0.0), ("odd calibration, trims", ODD, 0.0123456789), ("tight limits", TIGHT, 3.5e-5))


def commands(rng: random.Random) -> list[tuple[float, float, float, float]]:
    """A flight-like command sequence [N, N m] with limit-driving episodes (module docstring)."""
    out = []
    for k in range(N_SAMPLES):
        t = k * DT
        f = 0.98e-3 * (1.0 + 0.15 * math.sin(2 * math.pi * 1.5 * t)) + rng.gauss(0.0, 1e-5)
        tx = 0.3e-6 * math.sin(2 * math.pi * 7.0 * t) + rng.gauss(0.0, 2e-8)
        ty = 0.25e-6 * math.cos(2 * math.pi * 4.0 * t) + rng.gauss(0.0, 2e-8)
        tz = 0.08e-6 * math.sin(2 * math.pi * 2.0 * t) + rng.gauss(0.0, 5e-9)
        episode = (k // 250) % 8          # 25 ms episodes in turn, between normal flight
        if k % 250 < 60:
            if episode == 1:
                f = 3.0e-3                # beyond the rail / the amplitude limit
            elif episode == 2:
                ty = 2.0e-6               # pitch beyond the bias limit
            elif episode == 3:
                tz = 1.5e-6               # yaw beyond the split limit
            elif episode == 4:
                f, tx = 0.2e-3, 2.0e-6    # roll beyond what the thrust allows
            elif episode == 5:
                f = -1e-4                 # negative thrust
            elif episode == 6:
                f, tx = (math.nan, math.inf, 1e300)[k % 3], (0.0, 0.0, -math.inf)[k % 3]
        out.append((f, tx, ty, tz))
    return out


def run() -> dict[str, np.ndarray]:
    """Map the sequence for every case: the DriveBlock fields, flags and hits per block, counters, and
    the nominal model's solve / limit / forward wrench at a few commands."""
    rec: dict[str, np.ndarray] = {}
    for name, over, t_off in CASES:
        rng = random.Random(name)
        cmds = commands(rng)
        m = DriveMapper(override(MapperParams(), **over))
        cols = {f: [] for f in FIELDS}
        flags, hits = [], []
        k, t0 = 0, t_off
        while k < len(cmds):
            n = rng.randint(10, 20)
            if rng.random() < 0.04:
                b = m.ramp_down_block(t0, DT, n)     # a watchdog ramp between command blocks
            else:
                b = m.map_block(t0, DT, *(list(c) for c in zip(*cmds[k:k + n])))
                k += n
            t0 += n * DT
            for f in FIELDS:
                cols[f].extend(getattr(b, f))
            flags.append(b.limit_flags)
            hits.append(b.limit_hits)
        for f in FIELDS:
            rec[f"{name}/{f}"] = np.array(cols[f])
        rec[f"{name}/flags"] = np.array(flags)
        rec[f"{name}/hits"] = np.array(hits)
        rec[f"{name}/counts"] = np.array([m.flag_counts[n] for n in LIMIT_NAMES.values()] + [m.total_limit_hits])
        nominal = []
        for cmd in ((0.98e-3, 0.0, 0.0, 0.0), (1.2e-3, 0.3e-6, -0.2e-6, 0.1e-6), (0.3e-3, 1.5e-6, 1e-6, 0.5e-6)):
            m.reset()
            sol, fl = m.solve(*cmd, sweeps=10)
            lim, fl2 = m._limit(*sol)
            nominal.append((*sol, fl, *lim, fl2, *m.model.wrench(*sol)))
        rec[f"{name}/nominal"] = np.array(nominal)
    rec["compiled"] = np.array(jit.ENABLED)
    return rec


@pytest.mark.process
def test_compiled_and_interpreted_mappers_agree(tmp_path):
    here = run()
    env = dict(os.environ, BEE_JIT="0" if jit.ENABLED else "1")
    out = tmp_path / "other.npz"
    subprocess.run([sys.executable, str(Path(__file__).resolve()), str(out)], env=env, check=True, timeout=300)
    other = dict(np.load(out))
    assert bool(other.pop("compiled")) != bool(here.pop("compiled"))   # one side really ran each way
    assert set(other) == set(here)
    for name, _, _ in CASES:
        counts = here[f"{name}/counts"]
        assert np.array_equal(other[f"{name}/counts"], counts), name
        assert np.array_equal(other[f"{name}/flags"], here[f"{name}/flags"]), name
        assert np.array_equal(other[f"{name}/hits"], here[f"{name}/hits"]), name
        for f, scale in zip(FIELDS, (300.0, 300.0, 2 * math.pi, 300.0, 300.0, 300.0, 1.0)):
            a, b = here[f"{name}/{f}"], other[f"{name}/{f}"]
            assert a.shape == b.shape and np.all(np.isfinite(a)), (name, f)
            err = np.max(np.abs(a - b), initial=0.0)
            assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * scale), (name, f, err)
        a, b = here[f"{name}/nominal"], other[f"{name}/nominal"]
        assert np.array_equal(a[:, [4, 9]], b[:, [4, 9]]), name                      # solve / limit flags
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(a), axis=0)), name
    # the sequence reaches every limit in some case (else this comparison would not cover it)
    total = sum(here[f"{name}/counts"][:-1] for name, _, _ in CASES)
    assert all(total > 0), dict(zip(LIMIT_NAMES.values(), total))


def test_a_calibration_the_inverse_cannot_use_drives_nothing_and_says_so():
    """k_L = 0 or r_cp = 0 (inside their declared ranges) would divide by zero in the inverse: the kernel
    returns a code instead (a compiled kernel must not raise mid-block), map_block flags every commanded
    sample non-finite and holds mid-rail, and solve() raises as a Python division would."""
    for over in (dict(lift_coeff_ns2=0.0), dict(r_cp_m=0.0)):
        m = DriveMapper(override(MapperParams(), **over))
        b = m.map_block(0.0, DT, [1e-3] * 12, [0.0] * 12, [0.0] * 12, [0.0] * 12)
        assert b.limit_flags == LIMIT_NONFINITE and b.limit_hits == 12, over
        assert set(b.v_left_v + b.v_right_v) == {150.0} and set(b.amp_left_v + b.bias_v) == {0.0}, over
        assert m.flag_counts["nonfinite"] == 12, over
        with pytest.raises(ZeroDivisionError):
            m.solve(1e-3, 0.0, 0.0, 0.0)


@pytest.mark.process
def test_python_m_bee_common_jit_compiles_the_mapper_kernels():
    """`python -m bee_common.jit` (run after make setup, before real-time flight) warms the mapper group."""
    out = subprocess.run([sys.executable, "-m", "bee_common.jit"], env=dict(os.environ, BEE_JIT="1"),
                         capture_output=True, text=True, check=True, timeout=300).stdout
    assert "bee_control.mapper" in out, out


if __name__ == "__main__":   # the subprocess of the test: map in this process's mode, save the record
    np.savez(sys.argv[1], **run())
