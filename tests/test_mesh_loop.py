"""Plan, paint in the booth and score on a mesh workpiece (a closed box): the back face, away
from the gun, stays unpainted (spcp.experiments.mesh_loop)."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest


@pytest.mark.slow
def test_plan_paint_and_score_a_closed_box(tmp_path):
    from spcp.experiments.closed_loop import LOOP_OPTIONS
    from spcp.experiments.mesh_loop import format_mesh_summary, run_mesh_case
    from spcp.experiments.reference import FOLDER
    from spcp.planning.spec import FilmSpec

    options = replace(LOOP_OPTIONS, pop_size=12, n_gen=4, specs=(FilmSpec(2, 200),))
    s = run_mesh_case(tmp_path, FOLDER, "box-one", options, gun="consensus", points=1500,
                      spacing_m=0.004)
    print(format_mesh_summary(s))
    # the planner never saw the hidden faces, and the booth put no paint on them
    assert s.hidden_samples > s.n_points / 2
    assert s.hidden_points > 100 and s.hidden_max_um == 0.0 and s.back_max_um == 0.0
    # the painted choice is much nearer the target than the bare part, on the right region
    assert s.chosen.painted_f1 < 0.5 * s.nothing_f1
    assert s.chosen.painted_iou > 0.6
    # scored against the spec on the painted capture
    assert s.spec and s.spec[0]["n"] > 100 and 0 <= s.spec[0]["in_spec"] <= 1
    doc = json.loads((tmp_path / "mesh_loop.json").read_text())
    assert doc["case"] == "box-one" and (tmp_path / "best_trajectory.csv").is_file()
    with np.load(tmp_path / "painted-chosen" / "truth.npz") as z:
        assert z["thickness_um"].max() > 5.0
