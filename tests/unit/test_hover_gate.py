"""bee_control.hover_gate: the hover gate's |S_tau_hat| threshold from the robot's own settled hover."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from bee_common.schema import from_mapping
from bee_control.hover_gate import (HoverGateRuleParams, derive_gate, discard_s_tau_max, dwell_max,
                                    weighted_norm)

DT_S = 0.002          # the controller state's period (one 20-step window)
DWELL_S = 0.3
CONFIGURED = 2.5


def _hover(scale: float, seed: int, duration_s: float = 3.0, tau_s: float = 0.03):
    """A settled hover's weighted |S_tau|: |AR(1)| noise (correlation time ``tau_s``) of rms ``scale``."""
    rng = np.random.default_rng(seed)
    n = int(duration_s / DT_S)
    a = math.exp(-DT_S / tau_s)
    e = rng.normal(0.0, math.sqrt(1.0 - a * a), (n, 3))
    x = np.zeros((n, 3))
    for i in range(1, n):
        x[i] = a * x[i - 1] + e[i]
    t = np.arange(n) * DT_S
    return t, weighted_norm(scale * x, (1.0, 1.0, 0.2))


def _gate_holds(t, s, threshold, dwell_s=DWELL_S):
    """Samples at which a gate (threshold, dwell) holds, as flight_manager.gate_kernel judges them."""
    since, held = math.nan, []
    for ti, si in zip(t, s):
        if si > threshold:
            since = math.nan
            held.append(False)
            continue
        since = ti if math.isnan(since) else since
        held.append(ti - since >= dwell_s)
    return np.asarray(held)


def test_dwell_max_is_the_largest_value_over_the_dwell_before_each_sample():
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.001, 0.004, 400))          # irregular stamps
    v = rng.uniform(0.0, 5.0, t.size)
    v[50] = math.nan                                        # a missing sample: the gate does not hold over it
    m = dwell_max(t, v, DWELL_S)
    first = int(np.searchsorted(t, t[0] + DWELL_S))
    want = [np.max(np.where(np.isnan(v), np.inf, v)[(t >= t[i] - DWELL_S) & (t <= t[i])])
            for i in range(first, t.size)]
    np.testing.assert_array_equal(m, want)


def test_weighted_norm_is_the_gates_norm():
    s = np.array([[1.0, 2.0, 5.0], [0.0, 0.0, 6.0]])
    np.testing.assert_allclose(weighted_norm(s, (1.0, 1.0, 0.2)),
                               [math.sqrt(1 + 4 + 0.2 * 25), math.sqrt(0.2 * 36)], rtol=1e-15)


def test_a_noisier_robot_gets_a_gate_that_opens_as_often_as_the_quiet_one_does():
    p = HoverGateRuleParams()
    quiet = [_hover(1.0, k) for k in (1, 2)]
    noisy = [_hover(1.8, k) for k in (3, 4)]
    gq = derive_gate(quiet, CONFIGURED, DWELL_S, p)
    gn = derive_gate(noisy, CONFIGURED, DWELL_S, p)
    assert gq.s_tau_gate_radps == CONFIGURED and not gq.changed      # quiet: the configured gate already opens
    assert "would have held at" in gq.basis
    assert gn.changed and gn.s_tau_gate_radps == gn.derived_radps > CONFIGURED
    # the same noise shape scaled by 1.8: the quantile scales with it (within the sampling spread)
    always = HoverGateRuleParams(keep_fraction=1.0)                 # derive whatever the configured gate does
    q_quiet = derive_gate(quiet, 0.1, DWELL_S, always).derived_radps
    assert q_quiet < CONFIGURED
    assert gn.derived_radps / q_quiet == pytest.approx(1.8, rel=0.15)
    # on a fresh hover of the noisy robot, the configured gate almost never holds for the dwell; the derived
    # gate holds at about open_fraction of the settled samples (the rule's meaning)
    t, s = _hover(1.8, 9, duration_s=20.0)
    assert _gate_holds(t, s, CONFIGURED).mean() < 0.03
    assert _gate_holds(t, s, gn.s_tau_gate_radps).mean() == pytest.approx(p.open_fraction, abs=0.1)


def test_the_configured_gate_is_kept_while_it_opens_often_enough():
    flights = [_hover(1.0, k) for k in (5, 6)]
    held = np.mean(np.concatenate([dwell_max(t[t >= t[0] + 1.0], s[t >= t[0] + 1.0], DWELL_S) for t, s in flights])
                   <= CONFIGURED)
    assert 0.02 < held < 0.25               # the configured gate holds, but at less than open_fraction
    kept = derive_gate(flights, CONFIGURED, DWELL_S, HoverGateRuleParams(keep_fraction=held - 0.01))
    assert kept.s_tau_gate_radps == CONFIGURED and not kept.changed
    raised = derive_gate(flights, CONFIGURED, DWELL_S, HoverGateRuleParams(keep_fraction=held + 0.01))
    assert raised.s_tau_gate_radps == raised.derived_radps > CONFIGURED


def test_the_transient_before_settle_s_does_not_count():
    p = HoverGateRuleParams()
    flights = [_hover(1.8, k) for k in (3, 4)]
    disturbed = []
    for t, s in flights:
        s = s.copy()
        s[t < 0.9 * p.settle_s] += 20.0                    # the trimming flight's first second
        disturbed.append((t, s))
    assert derive_gate(disturbed, CONFIGURED, DWELL_S, p) == derive_gate(flights, CONFIGURED, DWELL_S, p)


def test_only_the_last_flights_count():
    p = HoverGateRuleParams(flights=2)
    early = _hover(4.0, 7)                                  # first trimming flight, estimates still moving
    late = [_hover(1.8, k) for k in (3, 4)]
    assert derive_gate([early] + late, CONFIGURED, DWELL_S, p) == derive_gate(late, CONFIGURED, DWELL_S, p)


def test_capped_and_too_few_samples_and_switched_off():
    p = HoverGateRuleParams(max_radps=4.0)
    g = derive_gate([_hover(5.0, k) for k in (1, 2)], CONFIGURED, DWELL_S, p)
    assert g.s_tau_gate_radps == 4.0 < g.derived_radps and g.basis.startswith("capped")
    short = [_hover(1.8, 1, duration_s=1.0 + DWELL_S + 40 * DT_S)]     # ~40 dwell maxima after settle_s
    g = derive_gate(short, CONFIGURED, DWELL_S, HoverGateRuleParams())
    assert g.s_tau_gate_radps == CONFIGURED and math.isnan(g.derived_radps) and "fewer than" in g.basis
    assert derive_gate([], CONFIGURED, DWELL_S, HoverGateRuleParams()).s_tau_gate_radps == CONFIGURED
    off = derive_gate([_hover(1.8, k) for k in (3, 4)], CONFIGURED, DWELL_S, HoverGateRuleParams(enabled=False))
    assert off.s_tau_gate_radps == CONFIGURED and not off.changed


def test_discard_rule_keeps_its_ratio_to_the_gate_in_force():
    assert discard_s_tau_max(3.0, 2.5, 2.5) == 3.0
    assert discard_s_tau_max(3.0, 2.5, 3.5) == pytest.approx(3.0 * 3.5 / 2.5, rel=1e-15)
    # never stricter than the configured rule; no gate stated: the configured rule
    assert discard_s_tau_max(3.0, 2.5, 2.0) == 3.0
    assert discard_s_tau_max(3.0, 2.5, math.nan) == 3.0


def test_campaign_yaml_hover_gate_group_matches_the_dataclass():
    root = Path(__file__).resolve().parents[2] / "config"
    doc = yaml.safe_load((root / "campaign.yaml").read_text())["campaign"]["ros__parameters"]
    assert from_mapping(HoverGateRuleParams, doc["hover_gate"], "hover_gate.", require_all=True) == \
        HoverGateRuleParams()
    with pytest.raises(ValueError, match="hover_gate.open_fraction"):
        from_mapping(HoverGateRuleParams, {"open_fraction": 1.5}, "hover_gate.")
