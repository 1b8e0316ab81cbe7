"""The lure cases' closed loop: chosen trajectories painted in the booth and scored."""
from __future__ import annotations

import functools

import numpy as np
import pytest
from factories import km_model

from spcp.experiments.lure_cases import (PAINT_STREAM, lure_sample, paint_in_booth, painted_scores,
                                         prepare_case)
from spcp.planning.score import score_colors


@functools.lru_cache(maxsize=None)
def _sample(case: str):
    return lure_sample(case, n_points=1200, seed=0)


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_painting_the_samples_own_trajectories_gives_its_target(case):
    s = _sample(case)
    rgb, thick = paint_in_booth(s, s["trajectories"], s["paints"])
    # the sample's own random streams: the same sprayings, the same sensor noise
    np.testing.assert_array_equal(rgb, s["target_rgb"])
    np.testing.assert_array_equal(thick, s["thickness_um"])
    # a repeat spraying (streams of its own): other flow / position errors and sensor noise,
    # so it differs (measured at 1200 points: f1 0.20 in case1, whose repeat's flow paints
    # wider, 0.07 in case2), but by far less than the sample differs from the bare lure
    again, _ = paint_in_booth(s, s["trajectories"], s["paints"], stream=PAINT_STREAM)
    assert not np.array_equal(again, s["target_rgb"])
    rep = score_colors(again, s["base_rgb"], s["target_rgb"])
    bare = score_colors(s["base_rgb"], s["base_rgb"], s["target_rgb"])
    assert rep["f1"] < 0.5 * bare["f1"] and rep["iou"] > 0.7
    # a pass whose gun never opens is not sprayed; the others keep their own streams
    if len(s["paints"]) == 2:
        first, _ = paint_in_booth(s, [s["trajectories"][0], None], s["paints"])
        alone, _ = paint_in_booth(s, s["trajectories"][:1], s["paints"][:1])
        np.testing.assert_array_equal(first, alone)


def test_chosen_trajectory_is_painted_scored_and_shown(tmp_path):
    from PIL import Image

    from spcp.experiments.run_outputs import write_outputs
    from spcp.planning.search import solve

    s = _sample("case1")
    case, _ = prepare_case(km_model(), s, show_progress=False)
    res, _ = solve(case, pop_size=8, n_gen=2, seed=0, refine_iter=2)
    scores, rgb = painted_scores(case, res, s)
    for key in ("initial", "chosen"):
        sc = scores[key]
        print(key, sc)
        assert np.isfinite(sc["painted_f1"]) and 0.0 <= sc["painted_iou"] <= 1.0
        # the booth's true gun and film are not the model's: painted differs from predicted
        assert sc["painted_f1"] != pytest.approx(sc["predicted_f1"], abs=1e-6)
    assert scores["sample_trajectories"]["painted_f1"] < scores["initial"]["painted_f1"]
    assert np.isfinite(scores["chosen"]["painted_f1_sample_streams"])
    assert rgb.shape == s["target_rgb"].shape
    summary = write_outputs(tmp_path / "run", case, res, title="lure case1",
                            extra={"painted_in_booth": scores}, painted_rgb=rgb,
                            painted_f1=scores["chosen"]["painted_f1"])
    assert summary["painted_in_booth"]["chosen"]["painted_f1"] == scores["chosen"]["painted_f1"]
    plain = tmp_path / "plain"
    write_outputs(plain, case, res, title="lure case1")
    w4 = Image.open(tmp_path / "run" / "fig17_before_after.png").size[0]
    w3 = Image.open(plain / "fig17_before_after.png").size[0]
    assert w4 > 1.25 * w3  # a fourth column


def test_before_after_has_the_painted_panel():
    from spcp.figures.optimization import before_after

    s = _sample("case1")
    n = len(s["points_m"])
    f = np.array([0.2, 3.0])
    fig = before_after(s["points_m"], s["base_rgb"], s["target_rgb"], s["base_rgb"],
                       s["target_rgb"], title="t", f_initial=f, f_optimized=f,
                       painted_rgb=np.full((n, 3), 0.5), painted_f1=0.123)
    titles = [ax.get_title() for ax in fig.axes]
    assert "(d) painted in the booth, optimized path (f1 0.123)" in titles
    assert any(t.startswith("(h) color error, painted optimized\n(spray") for t in titles)
    fig3 = before_after(s["points_m"], s["base_rgb"], s["target_rgb"], s["base_rgb"],
                        s["target_rgb"], title="t", f_initial=f, f_optimized=f)
    assert not any("painted in the booth" in ax.get_title() for ax in fig3.axes)
    assert "(d) workpiece before painting" in [ax.get_title() for ax in fig3.axes]
