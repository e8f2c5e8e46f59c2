"""The real-time block protocol in one process (bee_sim.closed_loop.run_flight with ``lead_s``): a block of
B samples computed ``lead`` before its first sample is due, from the poses delivered by then, hovers as
well as lockstep - the estimator predicts each sample to its due time, so the lead is compensated.

Ideal transport (no DDS, no scheduling): this checks the control side of the protocol; what the graph
achieves on a machine is measured by bench/bench_realtime.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from bee_control.mapper import DriveMapper
from bee_control.window_loop import ModeRequest
from bee_sim.closed_loop import run_flight, spin_up_hover
from bee_sim.plant import Plant

from configured_stack import configured_stack

SETPOINT = (0.0, 0.0, 0.08)
DURATION_S, RMS_FROM_S = 2.0, 1.0


def _hover(window_steps: int, lead_s: float | None, seed: int = 1) -> tuple[str, np.ndarray]:
    cs = configured_stack()
    plant = Plant(cs.robot, cs.wall, cs.floor, 1e-4, np.random.default_rng(seed))
    plant.reset(SETPOINT)
    spin_up_hover(plant, 0.0, 1e-4)
    emu = cs.mocap_emulator(seed)
    loop = cs.window_loop()
    loop.request(ModeRequest("hover", SETPOINT))
    tr = run_flight(plant, emu, loop, DriveMapper(cs.mapper), duration_s=DURATION_S, window_steps=window_steps,
                    wall_x_m=cs.wall.x_m, lead_s=lead_s)
    a = tr.arrays()
    sel = a["t_s"] >= RMS_FROM_S
    return tr.status, np.sqrt(np.mean((a["position_m"][sel] - np.array(SETPOINT)) ** 2, axis=0))


@pytest.fixture(scope="module")
def lockstep():
    return _hover(20, None)


@pytest.mark.parametrize("block, lead_s", [(10, 1e-3), (20, 2e-3)])
def test_blocks_computed_a_lead_ahead_hover_within_the_goal_of_lockstep(lockstep, block, lead_s):
    """Issue 12's goal for the graph: hover RMS within 1.5x of lockstep for the same seed (here with
    ideal transport, for the configured 1 ms blocks and 1 ms lead and for 2 ms / 2 ms)."""
    status0, rms0 = lockstep
    status, rms = _hover(block, lead_s)
    assert status0 == "flying" and status == "flying"
    print(f"B={block} lead={lead_s * 1e3:.0f} ms: RMS {np.round(rms * 1e3, 2)} mm vs lockstep "
          f"{np.round(rms0 * 1e3, 2)} mm")
    assert np.linalg.norm(rms) <= 1.5 * np.linalg.norm(rms0)
