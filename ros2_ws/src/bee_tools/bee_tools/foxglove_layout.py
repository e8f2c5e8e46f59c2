"""The Foxglove layout for watching a flight (``config/foxglove_layout.json``), built with the
``foxglove-sdk``'s typed layout model so the file is in the format Foxglove imports.

Panels: 3D view of the mocap pose (``/bee/mocap/pose`` in ``world``) and the controller's estimate;
X and Z against the reference (``/bee/control/state``) with the raw mocap; the two drive voltages
(``/bee/drive``, sample 0 of each block); the controller mode and the flight events over time;
the latest event in full (reason, flight id).

``python -m bee_tools.foxglove_layout [FILE]`` rewrites the JSON (default: print it);
:data:`MESSAGE_PATHS` lists every message path the layout plots, checked against the message
types by the tests.
"""
from __future__ import annotations

import json
import sys

MESSAGE_PATHS = {
    "x_est": ("/bee/control/state", "position_m.x"),
    "x_ref": ("/bee/control/state", "ref_position_m.x"),
    "x_mocap": ("/bee/mocap/pose", "pose.position.x"),
    "z_est": ("/bee/control/state", "position_m.z"),
    "z_ref": ("/bee/control/state", "ref_position_m.z"),
    "z_mocap": ("/bee/mocap/pose", "pose.position.z"),
    "v_left": ("/bee/drive", "voltage_left_v[0]"),
    "v_right": ("/bee/drive", "voltage_right_v[0]"),
    "mode": ("/bee/control/state", "mode"),
    "event": ("/bee/flight/event", "kind"),
}
TOPIC_TYPES = {"/bee/control/state": "bee_msgs/msg/ControllerState", "/bee/mocap/pose": "geometry_msgs/msg/PoseStamped",
               "/bee/drive": "bee_msgs/msg/DriveSignal", "/bee/flight/event": "bee_msgs/msg/FlightEvent"}


def _path(key: str) -> str:
    topic, field = MESSAGE_PATHS[key]
    return f"{topic}.{field}"


def build():
    import foxglove.layouts as fl

    def series(key: str, label: str, color: str, dashed: bool = False):
        return fl.PlotSeries(value=_path(key), label=label, color=color, enabled=True,
                             timestamp_method="receiveTime", line_style="dashed" if dashed else "solid")

    def plot(title: str, ylabel: str, items):
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=items, show_legend=True, legend_display="floating", show_x_axis_labels=True,
            show_y_axis_labels=True, is_synced=True, x_axis_val="timestamp", y_axis_label=ylabel,
            time_window_mode="sliding", following_view_width=10.0))

    three_d = fl.ThreeDeePanel(title="pose (mocap, world frame)", config=fl.ThreeDeeConfig(
        follow_tf="world", topics={"/bee/mocap/pose": fl.BaseRendererPoseTopicSettings(
            visible=True, type="axis", axis_scale=0.02)}))
    x_plot = plot("X [m]: estimate, reference, mocap", "X [m]",
                  [series("x_est", "X estimate", "#1f77b4"), series("x_ref", "X reference", "#000000", True),
                   series("x_mocap", "X mocap", "#aec7e8")])
    z_plot = plot("Z [m]: estimate, reference, mocap", "Z [m]",
                  [series("z_est", "Z estimate", "#d62728"), series("z_ref", "Z reference", "#000000", True),
                   series("z_mocap", "Z mocap", "#ff9896")])
    drive = plot("drive [V] (sample 0 of each block)", "V",
                 [series("v_left", "left actuator", "#2ca02c"), series("v_right", "right actuator", "#9467bd")])
    states = fl.StateTransitionsPanel(title="mode and events", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=_path("mode"), label="controller mode", timestamp_method="receiveTime"),
               fl.StateTransitionsSeries(value=_path("event"), label="flight event", timestamp_method="receiveTime")],
        is_synced=True, show_legend=True))
    events = fl.RawMessagesPanel(title="latest flight event", config=fl.RawMessagesConfig(
        topic_path="/bee/flight/event", expansion="all"))

    def split(direction, *items):
        return fl.SplitContainer(direction=direction, items=[fl.SplitItem(proportion=p, content=c) for p, c in items])
    return fl.Layout(content=split(
        "row",
        (2, split("column", (3, three_d), (2, events))),
        (3, split("column", (1, x_plot), (1, z_plot), (1, drive), (1, states)))))


def layout_json() -> str:
    """The layout as indented JSON (stable, for the committed file)."""
    return json.dumps(json.loads(build().to_json()), indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = layout_json()
    if argv:
        with open(argv[0], "w", encoding="utf-8") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
