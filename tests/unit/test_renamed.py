"""The `_nm` -> `_n_m` rename (issue 11): old names in settings are refused naming the new one; records and
files written before the rename are still read (docs/interfaces.md, "Record compatibility")."""
from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest
import yaml

from bee_common.schema import RENAMED, from_mapping, rename_old_keys

ROOT = Path(__file__).resolve().parents[2]
OLD_OF = {new: old for old, new in RENAMED.items()}


def _to_old(doc):
    """``doc`` with every renamed key back at its old name (what a file written before the rename holds)."""
    if isinstance(doc, dict):
        return {OLD_OF.get(k, k): _to_old(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_to_old(v) for v in doc]
    return doc


def _param_classes():
    from bee_control.adaptive_tracking import TrackingParams
    from bee_control.cascaded import CascadedParams
    from bee_control.controller_node import ControllerNodeParams
    from bee_control.mapper import MapperParams
    from bee_experiments.experiments import CampaignParams
    from bee_sim.plant import RobotParams
    return (TrackingParams, CascadedParams, ControllerNodeParams, MapperParams, CampaignParams, RobotParams)


def _renamed_fields():
    return [(cls, f.name) for cls in _param_classes() for f in dataclasses.fields(cls) if f.name in OLD_OF]


def test_every_renamed_parameter_is_a_parameter_and_the_old_name_is_refused_naming_the_new_one():
    fields = _renamed_fields()
    assert {name for _, name in fields} == {"tau_o_bound_n_m", "torque_max_n_m", "initial_tau_o_n_m",
                                            "trim_torque_n_m", "min_torque_margin_n_m", "trim_settled_n_m",
                                            "rot_damping_n_m_s", "torque_noise_n_m"}
    for cls, new in fields:
        value = getattr(cls(), new)
        with pytest.raises(ValueError) as exc:
            from_mapping(cls, {OLD_OF[new]: value}, prefix="grp.")
        msg = str(exc.value)
        assert f"'grp.{OLD_OF[new]}' is now 'grp.{new}'" in msg, msg
        assert "\n" not in msg
        assert from_mapping(cls, {new: value}, prefix="grp.") == cls()


def test_an_unknown_name_that_was_never_renamed_is_refused_as_before():
    from bee_experiments.experiments import CampaignParams
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) campaign.min_torque_margin; known:"):
        from_mapping(CampaignParams, {"min_torque_margin": 1e-7}, prefix="campaign.")


class _FakeNode:
    """What reject_unknown_parameters reads of a node: declared parameters and the file's overrides."""

    def __init__(self, declared, overrides):
        self._parameters = dict.fromkeys(declared)
        self._parameter_overrides = dict.fromkeys(overrides)

    def get_name(self):
        return "controller"


def test_a_node_refuses_an_old_name_in_its_parameter_file_naming_the_new_one():
    from bee_common.node_support import ParameterError, reject_unknown_parameters
    node = _FakeNode(["tracking.torque_max_n_m"], ["tracking.torque_max_n_m", "tracking.torque_max_nm"])
    with pytest.raises(ParameterError) as exc:
        reject_unknown_parameters(node)
    assert "'tracking.torque_max_nm' is now 'tracking.torque_max_n_m'" in str(exc.value)
    reject_unknown_parameters(_FakeNode(["tracking.torque_max_n_m"], ["tracking.torque_max_n_m"]))


def _yaml_keys(doc):
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield str(k)
            yield from _yaml_keys(v)
    elif isinstance(doc, list):
        for v in doc:
            yield from _yaml_keys(v)


def test_no_old_name_is_left_in_the_messages_and_parameter_files():
    fields = set()
    for p in sorted((ROOT / "ros2_ws/src/bee_msgs").glob("*/*.[ms][sr][gv]")):
        for line in p.read_text().splitlines():
            m = re.match(r"\s*[\w/]+(?:\[\d*\])?\s+(\w+)", line.split("#")[0])
            if m and line.strip() != "---":
                fields.add(m.group(1))
    assert {"tau_o_n_m", "torque_cmd_n_m", "torque_x_n_m", "trim_tau_o_n_m"} <= fields
    assert fields & set(RENAMED) == set()
    keys = set()
    for p in sorted((ROOT / "config").rglob("*.yaml")):
        keys |= set(_yaml_keys(yaml.safe_load(p.read_text())))
    assert "min_torque_margin_n_m" in keys and "rot_damping_n_m_s" in keys
    assert keys & set(RENAMED) == set()


def test_a_record_written_with_the_old_field_names_is_read_by_the_ilc_reader(tmp_path):
    """CDR carries no field names: today's ControllerState bytes decode under the old definition (rosbags, from
    the old .msg text) to the same values, and read_flight reads a bag of the old schema written by rosbags."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    from bee_ilc.flight_data import read_flight
    from bee_msgs.msg import ControllerState, FlightEvent
    from bee_record import msg_definitions
    from bee_record.bag import BagWriter, qos_profile_dict

    new_def = msg_definitions.message_definition("bee_msgs/msg/ControllerState").text
    root, sep, deps = new_def.partition("\n" + "=" * 80)
    old_root = re.sub(r"\b(" + "|".join(OLD_OF) + r")\b", lambda m: OLD_OF[m.group(1)], root)
    assert "tau_o_nm" in old_root and "torque_cmd_nm" in old_root and "tau_o_n_m" not in old_root

    s = ControllerState(mode=4, traj_time_s=0.25, eps_i=0.01, eps_j=-0.02, t_o_mps2=0.3)
    s.header.stamp = Time(sec=3, nanosec=500_000_000)
    s.tau_o_n_m.x, s.tau_o_n_m.y, s.tau_o_n_m.z = 1.5e-7, -2.5e-7, 4e-8
    s.torque_cmd_n_m.x = 7e-7
    cdr = serialize_message(s)
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(old_root, "bee_msgs/msg/ControllerState"))
    old = store.deserialize_cdr(cdr, "bee_msgs/msg/ControllerState")
    assert (old.tau_o_nm.x, old.tau_o_nm.y, old.tau_o_nm.z, old.torque_cmd_nm.x) == (1.5e-7, -2.5e-7, 4e-8, 7e-7)

    pose = PoseStamped()
    pose.header.stamp = s.header.stamp
    pose.pose.orientation.w = 1.0
    ended = FlightEvent(kind=FlightEvent.ENDED, reason="timeout", source="controller", flight_id="f0")
    ended.header.stamp = s.header.stamp
    qos = [qos_profile_dict()]
    with BagWriter(tmp_path / "old_record") as bag:
        bag.add_topic("/bee/mocap/pose", "geometry_msgs/msg/PoseStamped", qos)
        bag.add_topic("/bee/control/state", "bee_msgs/msg/ControllerState", qos,
                      definition_text=old_root + sep + deps, type_hash="")
        bag.add_topic("/bee/flight/event", "bee_msgs/msg/FlightEvent", qos)
        for i, (topic, data) in enumerate((("/bee/mocap/pose", serialize_message(pose)),
                                           ("/bee/control/state", store.serialize_cdr(old, old.__msgtype__)),
                                           ("/bee/flight/event", serialize_message(ended)))):
            bag.write(topic, data, 1_000 + i, 1_000 + i)
    rec = read_flight(tmp_path / "old_record")
    assert [rec.state_est[k][0] for k in ("tau_o_x", "tau_o_y", "tau_o_z", "eps_i", "t_o")] == \
        [1.5e-7, -2.5e-7, 4e-8, 0.01, 0.3]
    assert rec.outcome == "timeout"


def _open_loop_result():
    return {"index": 0, "record_path": "trim/open_loop00", "usable": True, "reason": "", "samples": 70,
            "residual_n_m": [1e-8, -2e-8], "tau_o_hat_flown_n_m": [0.0, 0.0, 0.0],
            "tau_o_hat_new_n_m": [1e-8, -2e-8, 0.0]}


def test_a_progress_file_of_before_the_rename_resumes_with_the_same_state(tmp_path):
    from bee_experiments.progress import PROGRESS_FORMAT, CampaignProgress, ProgressError
    from test_progress import WALL_X_M, _progress
    st = dataclasses.replace(_progress(), open_loop_results=[_open_loop_result()])
    old = _to_old(st.to_json_dict(WALL_X_M))
    assert "trim_tau_next_nm" in old and "residual_nm" in old["open_loop_results"][0]
    old["format"] = "beeflight.perch_progress/2"
    (tmp_path / "progress.json").write_text(json.dumps(old))
    back = CampaignProgress.load(tmp_path / "progress.json")
    assert back.to_json_dict(WALL_X_M) == st.to_json_dict(WALL_X_M)
    assert back.to_json_dict()["format"] == PROGRESS_FORMAT != "beeflight.perch_progress/2"
    both = {**old, "trim_tau_next_n_m": []}
    (tmp_path / "progress.json").write_text(json.dumps(both))
    with pytest.raises(ProgressError, match="both 'trim_tau_next_nm' and its new name 'trim_tau_next_n_m'"):
        CampaignProgress.load(tmp_path / "progress.json")


def test_a_trim_file_of_version_1_is_read(tmp_path):
    from bee_control.adaptive_tracking import AdaptiveEstimates
    from bee_control.trim_store import load_trim, save_trim
    est = AdaptiveEstimates(0.2, 0.01, -0.03, (1e-7, -2e-7, 3e-8))
    save_trim(tmp_path / "trim.json", est)
    doc = json.loads((tmp_path / "trim.json").read_text())
    assert doc["version"] == 2 and "tau_o_n_m" in doc
    (tmp_path / "old.json").write_text(json.dumps({**_to_old(doc), "version": 1}))
    assert "tau_o_nm" in (tmp_path / "old.json").read_text()
    assert load_trim(tmp_path / "old.json") == est


def test_a_summary_of_format_1_reads_as_format_2(tmp_path):
    from bee_experiments import report
    from bee_experiments.report import ExperimentSummary
    from test_report import _series, _trims
    for kind, writer, data in (("hover", report.write_hover_report, _series(hover=True)),
                               ("trim", report.write_trim_report, _trims(2))):
        s = ExperimentSummary(kind, kind, "2025", 1.0, True, "ok", 1, "robot.yaml", 0.2)
        writer(tmp_path / kind, s, data)
        new = report.load_summary(tmp_path / kind / "summary.json")
        old = _to_old(new)
        old["format"] = "beeflight.summary/1"
        if kind == "hover":
            assert "single_loop" in new["controllers"]
            old["controllers"] = {("single" if k == "single_loop" else k): v for k, v in old["controllers"].items()}
            for f in old["flights"]:
                f["controller"] = "single" if f["controller"] == "single_loop" else f["controller"]
        else:
            assert "tau_o_x_start_nm" in old["trim"]["flights"][0]
        (tmp_path / kind / "old.json").write_text(json.dumps(old))
        assert report.load_summary(tmp_path / kind / "old.json") == new


def test_rename_old_keys_leaves_values_and_new_names_alone():
    doc = {"a": [{"tau_o_nm": [1, 2, 3], "x": "tau_o_nm"}], "tau_o_n_m": 1}
    assert rename_old_keys(doc) == {"a": [{"tau_o_n_m": [1, 2, 3], "x": "tau_o_nm"}], "tau_o_n_m": 1}
