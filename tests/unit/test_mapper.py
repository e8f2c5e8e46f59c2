"""Drive mapper: round trip through the plant's stroke-averaged model, waveform, limits."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bee_control.mapper import (LIMIT_AMPLITUDE, LIMIT_BIAS, LIMIT_NONFINITE, LIMIT_RAIL,
                                LIMIT_SLEW, LIMIT_SPLIT, LIMIT_THRUST, LIMIT_TORQUE,
                                DriveMapper, MapperParams, carrier_peak)
from bee_common.schema import override, to_mapping
from bee_sim import actuation

DT = 1e-4


def calibration_of(mp: MapperParams) -> actuation.ActuatorCalibration:
    """The plant's calibration with every field equal to the mapper's nominal one."""
    names = {f.name for f in dataclasses.fields(actuation.ActuatorCalibration)}
    values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in to_mapping(mp).items()
              if k in names}
    assert set(values) == names  # the mapper mirrors every calibration constant
    return actuation.ActuatorCalibration(**values)


def _const(mapper, cmd, n=20, t0=0.0):
    return mapper.map_block(t0, DT, [cmd[0]] * n, [cmd[1]] * n, [cmd[2]] * n, [cmd[3]] * n)


ODD = dict(stroke_offset_rad=[0.04, -0.02], drag_asymmetry=[0.02, -0.01],
           thrust_misalignment_rad=[0.05, -0.03], gain_rad_per_v=[2.85e-3, 2.75e-3],
           resonance_hz=[119.0, 121.5], damping_ratio=[0.2, 0.21], lag_s=[5e-5, 0.0])
COMMANDS = [(1.0e-3, 0.0, 0.0, 0.0), (1.1e-3, 0.3e-6, -0.1e-6, 0.1e-6),
            (0.8e-3, -0.5e-6, 0.3e-6, -0.1e-6), (1.3e-3, 0.2e-6, 0.25e-6, 0.15e-6)]


@pytest.mark.parametrize("calib", ["nominal", "odd"])
@pytest.mark.parametrize("cmd", COMMANDS)
def test_round_trip_through_plant_model(calib, cmd):
    # Tolerance: after the warm start has settled (a few samples of a constant command)
    # the inverse is exact to solver precision; 1e-6 of hover thrust and 1e-12 N m
    # (1e-6 of the ~1 uNm torque authority) are stated here.
    mp = MapperParams() if calib == "nominal" else override(MapperParams(), **ODD)
    block = _const(DriveMapper(mp), cmd)
    assert block.limit_flags & ~LIMIT_SLEW == 0  # reachable, no limit (slew at start-up)
    drive = (block.amp_left_v[-1], block.amp_right_v[-1], block.bias_v[-1], block.split[-1])
    wrench = actuation.stroke_averaged_wrench(calibration_of(mp), *drive)
    assert wrench[0] == pytest.approx(cmd[0], abs=1e-9)
    assert np.allclose(wrench[1:], cmd[1:], atol=1e-12, rtol=0.0)


def test_modulation_scheme():
    m = DriveMapper()
    hover = _const(m, (1.0e-3, 0.0, 0.0, 0.0))
    a0 = hover.amp_left_v[-1]
    assert a0 == pytest.approx(hover.amp_right_v[-1]) and hover.bias_v[-1] == 0.0
    more = _const(DriveMapper(), (1.44e-3, 0.0, 0.0, 0.0))
    assert more.amp_left_v[-1] / a0 == pytest.approx(1.2, rel=1e-3)  # thrust ~ amplitude^2
    roll = _const(DriveMapper(), (1.0e-3, 0.3e-6, 0.0, 0.0))
    assert roll.amp_left_v[-1] > a0 > roll.amp_right_v[-1]          # differential amplitude
    pitch = _const(DriveMapper(), (1.0e-3, 0.0, 0.3e-6, 0.0))
    assert pitch.bias_v[-1] != 0.0 and pitch.split[-1] == pytest.approx(0.0, abs=1e-9)
    yaw = _const(DriveMapper(), (1.0e-3, 0.0, 0.0, 0.1e-6))
    assert yaw.split[-1] != 0.0 and yaw.amp_left_v[-1] == pytest.approx(yaw.amp_right_v[-1])


def test_waveform_matches_plant_contract_and_phase_is_time_based():
    mp = MapperParams()
    m = DriveMapper(mp)
    t0 = 0.123
    _const(m, COMMANDS[1], t0=t0 - 20 * DT)  # settle the warm start and the slew limiter
    b = _const(m, COMMANDS[1], n=100, t0=t0)
    ph = (2 * math.pi * mp.carrier_hz * (t0 + DT * np.arange(100))) % (2 * math.pi)
    assert np.allclose(b.carrier_phase_rad, ph, atol=1e-9)
    vl, vr = actuation.drive_voltages(calibration_of(mp), ph, b.amp_left_v[-1],
                                      b.amp_right_v[-1], b.bias_v[-1], b.split[-1])
    assert np.allclose(b.v_left_v, vl, atol=1e-9) and np.allclose(b.v_right_v, vr, atol=1e-9)
    # the same time gives the same phase in a fresh mapper (deterministic from time)
    b2 = _const(DriveMapper(mp), COMMANDS[1], n=5, t0=t0)
    assert b2.carrier_phase_rad == b.carrier_phase_rad[:5]


def test_rail_limit():
    mp = override(MapperParams(), max_amplitude_v=300.0)  # only the rail limits
    b = _const(DriveMapper(mp), (3.0e-3, 0.0, 0.0, 0.0), n=200)
    assert b.limit_flags & LIMIT_RAIL and not b.limit_flags & LIMIT_AMPLITUDE
    assert min(b.v_left_v + b.v_right_v) >= 0.0 and max(b.v_left_v + b.v_right_v) <= 300.0
    assert b.amp_left_v[-1] == pytest.approx(150.0)  # the whole half-rail
    assert b.limit_hits == 200
    # with a bias the headroom shrinks on one side: A <= 150 - |bias|
    b = _const(DriveMapper(mp), (1.6e-3, 0.0, 0.5e-6, 0.0), n=200)
    assert b.limit_flags & LIMIT_RAIL
    assert b.amp_left_v[-1] == pytest.approx(150.0 - abs(b.bias_v[-1]))


def test_amplitude_bias_split_limits():
    mp = override(MapperParams(), max_amplitude_v=100.0, max_bias_v=5.0, max_split=0.05)
    b = _const(DriveMapper(mp), (1.0e-3, 0.0, 0.0, 0.0))
    assert b.limit_flags & LIMIT_AMPLITUDE and max(b.amp_left_v) <= 100.0
    b = _const(DriveMapper(mp), (0.6e-3, 0.0, 0.6e-6, 0.0))
    assert b.limit_flags & LIMIT_BIAS and max(abs(x) for x in b.bias_v) <= 5.0
    b = _const(DriveMapper(mp), (0.6e-3, 0.0, 0.0, 0.2e-6))
    assert b.limit_flags & LIMIT_SPLIT and max(abs(x) for x in b.split) <= 0.05


def test_slew_limit_per_sample():
    mp = override(MapperParams(), slew_limit_v_per_sample=5.0)
    b = _const(DriveMapper(mp), (1.0e-3, 0.0, 0.0, 0.0), n=400)
    v = np.array((150.0,) + b.v_left_v)
    assert np.max(np.abs(np.diff(v))) <= 5.0 + 1e-9
    assert b.limit_flags & LIMIT_SLEW
    # the default limit leaves the steady 120 Hz carrier untouched
    m = DriveMapper()
    _const(m, (1.0e-3, 0.0, 0.0, 0.0), n=400)
    assert _const(m, (1.0e-3, 0.0, 0.0, 0.0), n=400, t0=0.04).limit_flags == 0


def test_thrust_torque_and_nonfinite_flags_and_counts():
    m = DriveMapper()
    b = _const(m, (-1e-4, 0.0, 0.0, 0.0), n=10)
    assert b.limit_flags == LIMIT_THRUST and set(b.amp_left_v) == {0.0}
    b = _const(m, (0.2e-3, 2e-6, 0.0, 0.0), n=10)  # roll beyond what 0.2 mN allows
    assert b.limit_flags & LIMIT_TORQUE
    b = m.map_block(0.0, DT, [1e-3, math.nan, 1e-3], [0.0, 0.0, math.inf], [0.0] * 3, [0.0] * 3)
    assert b.limit_flags & LIMIT_NONFINITE and b.limit_hits >= 2
    assert all(math.isfinite(v) for v in b.v_left_v + b.v_right_v)
    assert m.flag_counts["nonfinite"] == 2 and m.flag_counts["thrust"] == 10
    assert m.total_limit_hits >= 22


def test_ramp_down_to_mid_rail():
    mp = override(MapperParams(), ramp_down_rate_vps=2000.0)
    m = DriveMapper(mp)
    _const(m, (1.0e-3, 0.2e-6, 0.3e-6, 0.1e-6), n=50)
    a0 = m._drive[0]
    b = m.ramp_down_block(0.005, DT, 1000)
    amps = np.array(b.amp_left_v)
    assert np.all(np.diff(amps) <= 0.0)
    assert amps[0] == pytest.approx(a0 - 2000.0 * DT)
    k0 = int(math.ceil(a0 / (2000.0 * DT)))
    assert amps[k0 + 5] == 0.0 and b.bias_v[-1] == 0.0 and b.split[-1] == 0.0
    assert b.v_left_v[-1] == pytest.approx(mp.v_mid_v) and b.v_right_v[-1] == pytest.approx(150.0)


def test_trims_and_reset():
    mp = override(MapperParams(), trim_torque_n_m=[0.0, 0.2e-6, 0.0], trim_bias_v=0.0)
    trimmed = _const(DriveMapper(mp), (1.0e-3, 0.0, 0.0, 0.0))
    direct = _const(DriveMapper(), (1.0e-3, 0.0, 0.2e-6, 0.0))
    assert trimmed.bias_v[-1] == pytest.approx(direct.bias_v[-1])
    volt = _const(DriveMapper(override(MapperParams(), trim_bias_v=3.0, trim_amp_diff_v=2.0)),
                  (1.0e-3, 0.0, 0.0, 0.0))
    plain = _const(DriveMapper(), (1.0e-3, 0.0, 0.0, 0.0))
    assert volt.bias_v[-1] == pytest.approx(3.0)
    assert volt.amp_left_v[-1] - plain.amp_left_v[-1] == pytest.approx(2.0)
    m = DriveMapper()
    _const(m, (1.0e-3, 0.0, 0.0, 0.0))
    m.reset()
    b = m.ramp_down_block(0.0, DT, 3)
    assert b.v_left_v == (150.0, 150.0, 150.0)


def test_carrier_peak_and_argument_checks():
    p = np.linspace(0, 2 * math.pi, 200001)
    for s in (0.0, 0.3, 1.0):
        assert carrier_peak(s) == pytest.approx(np.max(np.abs(np.sin(p) + 0.5 * s * np.sin(2 * p))),
                                                abs=1e-9)
    m = DriveMapper()
    with pytest.raises(ValueError, match="equally long"):
        m.map_block(0.0, DT, [1e-3, 1e-3], [0.0], [0.0], [0.0])
    with pytest.raises(ValueError, match="dt_s"):
        m.map_block(0.0, 0.0, [1e-3], [0.0], [0.0], [0.0])
    with pytest.raises(ValueError, match="v_mid_v"):
        override(MapperParams(), v_mid_v=300.0)


def _random_limits(rng, rail: float) -> dict:
    """Limits and trims drawn over their declared ranges (bee_control.mapper.MapperParams)."""
    return dict(v_rail_v=rail, v_mid_v=rng.uniform(0.02, 0.98) * rail,
                slew_limit_v_per_sample=rng.uniform(0.1, 1000.0), max_amplitude_v=rng.uniform(0.0, 1000.0),
                max_bias_v=rng.uniform(0.0, 500.0), max_split=rng.uniform(0.0, 1.0),
                trim_amp_diff_v=rng.uniform(-100.0, 100.0), trim_bias_v=rng.uniform(-100.0, 100.0),
                trim_split=rng.uniform(-1.0, 1.0), ramp_down_rate_vps=10 ** rng.uniform(0.0, 7.0),
                trim_torque_n_m=tuple(rng.uniform(-1e-5, 1e-5) for _ in range(3)))


def test_limits_outside_the_safe_envelope_are_refused_naming_the_parameter():
    """|bias| up to the rail headroom min(v_mid, rail - v_mid) keeps the drive's mean inside the rail;
    beyond it the mapper would invert the stroke (negative amplitude), so such limits never start."""
    assert MapperParams().max_bias_v <= MapperParams().rail_headroom_v       # today's config is inside
    for mid, bias in ((150.0, 150.0), (100.0, 100.0), (250.0, 50.0)):        # at the headroom: allowed
        MapperParams(v_mid_v=mid, max_bias_v=bias)
    for mid, bias, head in ((150.0, 150.5, 150.0), (100.0, 120.0, 100.0), (250.0, 60.0, 50.0)):
        with pytest.raises(ValueError, match=rf"'max_bias_v' = {bias:g} V is outside the actuator's safe "
                                             rf"envelope.*<= min\(v_mid_v, v_rail_v - v_mid_v\) = {head:g} V"):
            MapperParams(v_mid_v=mid, max_bias_v=bias)
    with pytest.raises(ValueError, match="max_bias_v"):     # as the node reads it (one line at start-up)
        from bee_common.schema import from_mapping
        from_mapping(MapperParams, {"max_bias_v": 200.0}, prefix="mapper.")


def test_property_the_drive_never_leaves_the_actuators_safe_envelope():
    """Property (seeded random sweep: hypothesis is not in the venv): for limits, trims, rails and mid-rails
    drawn over their declared ranges, either the limits are refused at construction (|max_bias_v| beyond the
    rail headroom) or, for random command blocks -- huge, negative, NaN and inf included -- with and without
    the real-time look-ahead samples (hold_ahead) and the watchdog ramp after them, every sample is finite and
    inside [0, v_rail_v], moves at most slew_limit_v_per_sample (also across blocks), and its drive parameters honour every limit with the waveform they describe,
    v_mid + bias +- A carrier_peak(split), inside the rail (tolerance: float rounding of the rail, 1e-12 x
    1000 V). Without the start-up refusal, a bias beyond the headroom gives A < 0: an inverted stroke."""
    import random
    rng = random.Random(20261217)
    specials = (float("nan"), float("inf"), -float("inf"), 1e300, -1e300, 1e9, -1e9, 0.0, -0.0, 5e-324)
    refused = accepted = samples = 0
    for case in range(300):
        rail = rng.uniform(1.0, 1000.0)
        limits = _random_limits(rng, rail)
        head = min(limits["v_mid_v"], rail - limits["v_mid_v"])
        if rng.random() < 0.5:           # half the cases inside the bias envelope (the draw is mostly outside)
            limits["max_bias_v"] = rng.uniform(0.0, head)
        if limits["max_bias_v"] > head:
            with pytest.raises(ValueError, match="'max_bias_v'"):
                MapperParams(**limits)
            refused += 1
            continue
        p = MapperParams(**limits)
        accepted += 1
        m = DriveMapper(p)
        prev = (p.v_mid_v, p.v_mid_v)
        t0 = rng.uniform(-10.0, 10.0)
        tol = 1e-12 * 1000.0
        for blk in range(8):
            n = rng.randint(1, 40)
            scale = 10 ** rng.uniform(-1.0, 2.0)        # 0.1x to 100x the hover wrench: limits active
            cols = [[rng.choice(specials) if rng.random() < 0.1 else rng.uniform(-1, 1) * scale * unit
                     for _ in range(n)] for unit in (2e-3, 1e-6, 1e-6, 1e-6)]
            cols[0] = [abs(f) if rng.random() < 0.8 else f for f in cols[0]]       # mostly positive thrust
            ahead = rng.randint(0, 20) if blk < 7 and rng.random() < 0.5 else 0   # real time's look-ahead, played
            b = m.map_block(t0, DT, *cols, hold_ahead=ahead) if blk < 7 else m.ramp_down_block(t0, DT, n)
            t0 += n * DT
            samples += n + ahead
            for k in range(n + ahead):
                if k == n:               # the look-ahead goes on from the block's last sample, as the next block
                    last = prev
                a_l, a_r, bias, split = b.amp_left_v[k], b.amp_right_v[k], b.bias_v[k], b.split[k]
                assert all(map(math.isfinite, (a_l, a_r, bias, split))), (case, blk, k)
                assert 0.0 <= a_l <= p.max_amplitude_v and 0.0 <= a_r <= p.max_amplitude_v, (case, blk, a_l, a_r)
                assert abs(bias) <= p.max_bias_v and abs(split) <= p.max_split, (case, blk, bias, split)
                reach = max(a_l, a_r) * carrier_peak(split)
                assert p.v_mid_v + bias - reach >= -tol and p.v_mid_v + bias + reach <= rail + tol, \
                    (case, blk, k, bias, reach, rail)
                for side, v in enumerate((b.v_left_v[k], b.v_right_v[k])):
                    assert math.isfinite(v) and 0.0 <= v <= rail, (case, blk, v, rail)
                    assert abs(v - prev[side]) <= p.slew_limit_v_per_sample * (1 + 1e-12) + 1e-9, (case, blk)
                prev = (b.v_left_v[k], b.v_right_v[k])
            if ahead:
                prev = last
    assert refused > 50 and accepted > 100 and samples > 15_000, (refused, accepted, samples)


def test_hold_ahead_appends_the_last_command_held_without_touching_the_mappers_state():
    """Real time: the look-ahead samples are what the next block would give if it repeated the last
    command, and the block and everything after it are exactly as without them."""
    n, m, dt = 20, 15, 1e-4
    rng = np.random.default_rng(5)
    cmds = [(1e-3 + 1e-4 * rng.standard_normal(n), 1e-7 * rng.standard_normal(n),
             1e-7 * rng.standard_normal(n), 1e-8 * rng.standard_normal(n)) for _ in range(3)]
    plain, ahead = DriveMapper(), DriveMapper()
    for b, c in enumerate(cmds):
        t0 = b * n * dt
        p = plain.map_block(t0, dt, *c)
        a = ahead.map_block(t0, dt, *c, hold_ahead=m)
        assert len(a.v_left_v) == n + m and a.v_left_v[:n] == p.v_left_v and a.v_right_v[:n] == p.v_right_v
        assert (a.limit_flags, a.limit_hits) == (p.limit_flags, p.limit_hits)
        assert ahead.total_limit_hits == plain.total_limit_hits and ahead._drive == plain._drive
        # the look-ahead = the next m samples of a copy that is given the last command m times
        held = DriveMapper()
        for bb in range(b):
            held.map_block(bb * n * dt, dt, *cmds[bb])
        held.map_block(t0, dt, *c)
        h = held.map_block(t0 + n * dt, dt, *([float(x[-1])] * m for x in c))
        assert a.v_left_v[n:] == h.v_left_v and a.v_right_v[n:] == h.v_right_v
        assert a.carrier_phase_rad[n:] == h.carrier_phase_rad
    with pytest.raises(ValueError, match="hold_ahead"):
        DriveMapper().map_block(0.0, dt, [], [], [], [], hold_ahead=3)
