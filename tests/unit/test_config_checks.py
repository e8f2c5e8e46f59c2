"""Values that must agree across the nodes' files (bee_common.config_checks): refused once, when a graph starts
(./bee up, the experiments' sessions), in one line naming both parameters and where each value came from."""
from __future__ import annotations

from pathlib import Path

import pytest

from conftest import ROOT


def _graph(name="sim_lockstep.yaml"):
    from bee_common.graph_runner import load_graph
    return load_graph(ROOT / "config" / "graphs" / name)[1]


@pytest.mark.parametrize("graph", sorted(p.name for p in (ROOT / "config" / "graphs").glob("*.yaml")))
def test_the_committed_graphs_agree(graph):
    from bee_common.graph_runner import config_disagreements
    assert config_disagreements(_graph(graph), ROOT) == []


def test_a_controller_gain_the_ilc_does_not_share_is_refused_before_any_node_starts(tmp_path):
    """An edited config/controller.yaml (the ILC's F would model a controller that does not fly)."""
    import yaml
    from bee_common.graph_runner import Graph, GraphError
    doc = yaml.safe_load((ROOT / "config" / "controller.yaml").read_text())
    doc["controller"]["ros__parameters"]["tracking"]["k_gamma_per_s"] = 60.0
    edited = tmp_path / "controller.yaml"
    edited.write_text(yaml.safe_dump(doc))
    specs = _graph()
    for s in specs:
        if s.name == "controller":
            s.params = [str(edited)]
    with pytest.raises(GraphError) as err:
        Graph(specs, ROOT)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"ilc_server ilc.fb_k_gamma_per_s = 80 (config/ilc.yaml) disagrees with controller "
                          f"tracking.k_gamma_per_s = 60 ({edited})"), msg


def test_the_pairs_are_only_checked_where_they_matter():
    """The open-loop F (ilc.closed_loop false) uses no controller gain; a graph without the ILC server has
    nothing to disagree with; two values are reported as two pairs, in one line."""
    from bee_common.graph_runner import Graph, GraphError, config_disagreements, parse_sets
    gains = parse_sets(["controller.tracking.lambda_1_per_s=9", "controller.tracking.r33_min=0.3"])
    assert config_disagreements(_graph(), ROOT, {**gains, "ilc_server": {"ilc.closed_loop": False}}) == []
    assert config_disagreements([s for s in _graph() if s.name != "ilc_server"], ROOT, gains) == []
    lines = config_disagreements(_graph(), ROOT, gains)
    assert [ln.split(" = ")[0] for ln in lines] == ["ilc_server ilc.fb_lambda[0]", "ilc_server ilc.fb_r33_min"]
    with pytest.raises(GraphError, match=r"fb_lambda\[0\] = 8.5 .* \(and 1 more such pair\(s\)\)$"):
        Graph(_graph(), ROOT, overrides=gains)


def test_schema_defaults_stand_in_for_a_value_no_file_sets():
    """A parameter left out of every file takes its node's default: the check compares what would run."""
    from bee_common.config_checks import disagreements, node_parameters
    ilc_file = ROOT / "config" / "ilc.yaml"
    params = {"controller": node_parameters("controller", [], Path(ROOT)),          # all defaults
              "ilc_server": node_parameters("ilc_server", [ilc_file], Path(ROOT),
                                            [("--set", {"ilc.fb_gamma_per_s": 100.0})])}
    lines = disagreements(params)
    assert lines == ["ilc_server ilc.fb_gamma_per_s = 100 (--set) disagrees with controller tracking.gamma_per_s = 150 "
                     "(default of TrackingParams): the ILC's closed-loop F models the controller's feedback "
                     "(config/ilc.yaml, fb_*); make them equal"]
