"""Per-step cost of the control cores (prints figures; no assertions).

* controller core: AdaptiveTrackingController.update (goal: median <= 15 us at 10 kHz) and
  the cascaded baseline, on states recorded from a closed-loop figure-9 flight of the
  controller's own model (tests/unit/nominal_model.py);
* estimator: estimate() per 100 us step and update_mocap() per 500 Hz sample;
* flight manager step (estimate + reference + controller);
* drive mapper: map_block per sample (blocks of 1, 10, 20 and 100 samples; goal: <= 2 us per sample
  in 10-20 sample blocks), compiled (bee_common.jit) and interpreted (the same kernels under BEE_JIT=0,
  in a subprocess on the same commands) in one run.

The controller cores are bee_common.jit kernels: the script measures them compiled and then, in a
child process of the same run with BEE_JIT=0, interpreted, and prints both with the ratio
(``--only compiled|interpreted`` runs one side).
Also: WindowLoop.run on 20-sample hover blocks without a pose inside (the lockstep window).

Run: python bench/bench_controller.py   (uses time.perf_counter_ns; CPU noise shows in p99)
"""
from __future__ import annotations

import array
import gc
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for sub in ("ros2_ws/src/bee_control", "tests/unit"):
    sys.path.insert(0, str(ROOT / sub))

from bee_control.adaptive_tracking import (AdaptiveEstimates,  # noqa: E402
                                           AdaptiveTrackingController, TrackingParams)
from bee_control.cascaded import CascadedController, CascadedParams  # noqa: E402
from bee_control.estimator import StateEstimator  # noqa: E402
from bee_control.flight_manager import FlightManager, FlightManagerParams  # noqa: E402
from bee_control.mapper import DriveMapper, MapperParams  # noqa: E402
from bee_control.reference import PolynomialTrajectory  # noqa: E402
from bee_control.window_loop import WindowLoop  # noqa: E402
from nominal_model import ModelTruth, NominalModel  # noqa: E402
from bee_common import jit  # noqa: E402

DT = 1e-4
TRUTH = AdaptiveEstimates(0.8, 0.08, -0.06, (0.3e-6, -0.2e-6, 0.05e-6))


_MEDIANS: dict[str, float] = {}


def _stats(samples_ns: list[int], per: int = 1, key: str = "") -> str:
    us = sorted(s / 1e3 / per for s in samples_ns)
    p99 = us[min(len(us) - 1, int(0.99 * len(us)))]
    if key:
        _MEDIANS[key] = statistics.median(us)
    return f"median {statistics.median(us):6.2f} us   p99 {p99:6.2f} us   (n = {len(us)})"


def _time_calls(fn, args_list, repeats: int = 3, setup=None) -> list[int]:
    """Per-call times [ns] of fn(*args) over args_list; the repeat with the lowest median
    (``setup()`` runs before each repeat so that every repeat sees the same history)."""
    clock = time.perf_counter_ns
    best: list[int] | None = None
    for _ in range(repeats):
        if setup is not None:
            setup()
        out = []
        gc.disable()
        for args in args_list:
            t0 = clock()
            fn(*args)
            out.append(clock() - t0)
        gc.enable()
        if best is None or statistics.median(out) < statistics.median(best):
            best = out
    return best


def _figure9_states() -> list[tuple]:
    """(t, estimate, reference) of each step of a closed-loop figure-9 flight of the controller's own model."""
    traj = PolynomialTrajectory()
    model = NominalModel(ModelTruth(unknowns=TRUTH))
    ctrl = AdaptiveTrackingController(TrackingParams(), AdaptiveEstimates())
    states = []
    for k in range(int(1.6 / DT)):
        t = k * DT
        est, ref = model.estimate(), traj.sample(t)
        states.append((t, est, ref))
        out = ctrl.update(t, est, ref)
        model.step(DT, out.thrust_norm_mps2, out.torque_n_m)
    return states


def _estimator_after(poses: list[tuple]) -> StateEstimator:
    """An estimator that has taken the first 40 mocap samples of ``poses``."""
    est = StateEstimator()
    for t, p, q in poses[:40]:
        est.update_mocap(t, p, q)
    return est


def cores() -> None:
    """The controller cores (compiled or interpreted as BEE_JIT says); medians in _MEDIANS."""
    jit.warm_up()
    states = _figure9_states()

    print("== controller cores (figure-9 flight, 16000 steps)")
    ctrl = AdaptiveTrackingController(TrackingParams(), AdaptiveEstimates())
    outs = []
    ns = _time_calls(lambda t, e, r: outs.append(ctrl.update(t, e, r)), states,
                     setup=lambda: (ctrl.reset(AdaptiveEstimates()), outs.clear()))
    assert not any(o.abort_reason for o in outs)  # timed the full law, not an abort path
    print(f"single-loop adaptive tracking update : {_stats(ns, key='update')}   goal: median <= 15 us")
    casc = CascadedController(CascadedParams(), AdaptiveEstimates())
    ns = _time_calls(lambda t, e, r: casc.update(t, e, r), states,
                     setup=lambda: casc.reset(AdaptiveEstimates()))
    print(f"cascaded baseline update             : {_stats(ns, key='cascaded')}")

    print("== estimator")
    est = StateEstimator()
    poses = [(t, e.position_m, e.quat_xyzw) for t, e, _ in states[::20]]
    ns = _time_calls(lambda t, p, q: est.update_mocap(t, p, q), poses, repeats=1)
    print(f"update_mocap (500 Hz)                : {_stats(ns, key='update_mocap')}")
    ns = _time_calls(lambda t: est.estimate(t), [(poses[-1][0] + 1e-4 * k,) for k in range(20)]
                     * 500)
    print(f"estimate (every step)                : {_stats(ns, key='estimate')}")

    print("== flight manager step (hover: estimate + setpoint + controller)")
    est = _estimator_after(poses)
    fm = FlightManager(FlightManagerParams(), AdaptiveTrackingController(TrackingParams()), est)
    t_arm = poses[39][0]
    fm.set_mode("hover", t_arm, setpoint_m=poses[39][1])
    steps = []
    ns = _time_calls(lambda t: steps.append(fm.step(t)),
                     [(t_arm + 1e-6 * k,) for k in range(10000)], repeats=1)
    assert all(s.mode == "hover" for s in steps)
    assert steps[-1].output.thrust_n > 0.0 and not steps[-1].output.abort_reason
    print(f"FlightManager.step                   : {_stats(ns, key='fm_step')}   goal: median <= 5 us")

    print("== window loop (hover, 20-sample blocks, no pose inside)")
    est = _estimator_after(poses)
    loop = WindowLoop(lambda: FlightManager(FlightManagerParams(),
                                            AdaptiveTrackingController(TrackingParams()), est),
                      TrackingParams().mass_kg, TrackingParams().gravity_mps2)
    loop.new_flight()
    loop.manager.set_mode("hover", t_arm, setpoint_m=poses[39][1])
    loop.run(t_arm, 20, DT, [])          # reports the arming event
    # one 2 ms window per mocap sample, the pose fed just before the window (none inside it)
    clock = time.perf_counter_ns
    ns, results = [], []
    gc.disable()
    for t, p, q in poses[40:760]:
        loop.manager.on_mocap(t, p, q)
        t0 = clock()
        results.append(loop.run(t, 20, DT, []))
        ns.append(clock() - t0)
    gc.enable()
    assert all(r.last.mode == "hover" and r.armed for r in results)
    print(f"WindowLoop.run, 20 samples           : {_stats(ns, key='window20')}   goal: well under 100 us")


def mapper() -> None:
    """The mapper on the commands of the figure-9 flight of the controller's own model."""
    states = _figure9_states()
    c = AdaptiveTrackingController(TrackingParams(), TRUTH)
    _mapper_section([(o.thrust_n, *o.torque_n_m) for o in (c.update(t, e, r) for t, e, r in states)])


MAPPER_BLOCKS = (1, 10, 20, 100)


def _mapper_figures(cmds: list[tuple]) -> dict[int, list[int]]:
    """Per-call times [ns] of DriveMapper.map_block over the commands in blocks of each size (float64
    arrays, as a WrenchBlock's fields arrive), in this process's jit mode."""
    jit.warm_up(("bee_control.mapper",))
    figures = {}
    for n in MAPPER_BLOCKS:
        blocks = []
        for b in range(0, len(cmds) - n + 1, n):
            blocks.append((b * DT, *(array.array("d", col) for col in zip(*cmds[b:b + n]))))
        m = DriveMapper(MapperParams())
        figures[n] = _time_calls(lambda t0, f, x, y, z: m.map_block(t0, DT, f, x, y, z), blocks, setup=m.reset)
    return figures


def _mapper_section(cmds: list[tuple]) -> None:
    """Compiled figures here, interpreted ones from a BEE_JIT=0 subprocess on the same commands."""
    print("== drive mapper (map_block per sample; commands of the figure-9 flight)")
    here = _mapper_figures(cmds)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cmds.json"
        path.write_text(json.dumps(cmds))
        out = subprocess.run([sys.executable, __file__, "--mapper-only", str(path)], capture_output=True, text=True,
                             env=dict(os.environ, BEE_JIT="0"), check=True).stdout
    interp = {int(k): v for k, v in json.loads(out.splitlines()[-1]).items()}
    mode = "compiled" if jit.ENABLED else "interpreted (BEE_JIT=0 here too)"
    for n in MAPPER_BLOCKS:
        goal = "   goal: <= 2 us" if n in (10, 20) else ""
        print(f"map_block, {n:3d}-sample blocks, {mode:<11s}: {_stats(here[n], per=n)}{goal}")
        print(f"map_block, {n:3d}-sample blocks, interpreted: {_stats(interp[n], per=n)}   "
              f"compiled / interpreted {statistics.median(here[n]) / statistics.median(interp[n]):.3f}")


_LABELS = (("update", "adaptive tracking update"), ("cascaded", "cascaded baseline update"),
           ("update_mocap", "estimator update_mocap"), ("estimate", "estimator estimate"),
           ("fm_step", "FlightManager.step"), ("window20", "WindowLoop.run, 20 samples"))


def main(argv: list[str]) -> None:
    only = argv[argv.index("--only") + 1] if "--only" in argv else ""
    if only:
        cores()
        print("MEDIANS " + " ".join(f"{k}={v:.4f}" for k, v in _MEDIANS.items()))
        return
    from bee_common import jit
    print(f"#### controller, compiled (numba, BEE_JIT={os.environ.get('BEE_JIT', '1')}: "
          f"enabled={jit.ENABLED})")
    cores()
    compiled = dict(_MEDIANS)
    print("#### interpreted (same kernels, BEE_JIT=0, child process)")
    out = subprocess.run([sys.executable, __file__, "--only", "interpreted"],
                         env={**os.environ, "BEE_JIT": "0"}, capture_output=True, text=True, check=True)
    lines = out.stdout.splitlines()
    print("\n".join(x for x in lines if not x.startswith("MEDIANS")))
    interp = dict(kv.split("=") for x in lines if x.startswith("MEDIANS") for kv in x.split()[1:])
    print("#### medians: compiled vs interpreted (same run)")
    for key, label in _LABELS:
        if key in compiled and key in interp:
            c, i = compiled[key], float(interp[key])
            print(f"{label:<36s} {c:8.2f} us  vs {i:8.2f} us   x{i / c:5.1f}")
    mapper()


if __name__ == "__main__":
    if sys.argv[1:2] == ["--mapper-only"]:        # the interpreted half of _mapper_section
        print(json.dumps(_mapper_figures([tuple(c) for c in json.loads(Path(sys.argv[2]).read_text())])))
    else:
        main(sys.argv[1:])
