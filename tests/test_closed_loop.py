"""The closed loop on a small booth case: target -> optimize -> booth paint -> score."""
from __future__ import annotations

import json

import pytest


@pytest.mark.slow
def test_closed_loop_small(tmp_path):
    from dataclasses import replace

    from spcp.experiments.closed_loop import LOOP_OPTIONS, build_model, format_summary, run_case
    from spcp.ingest.capture import load_capture

    model = build_model(tmp_path, points=500, kind="rf", calibrate=False)
    assert json.loads((model / "gun.json").read_text())["gun"] is not None  # one cone
    options = replace(LOOP_OPTIONS, pop_size=16, n_gen=5, strategy="full")
    s = run_case(tmp_path / "one", model, "one", options, rounds=2)
    print(format_summary(s))
    c, i = s.chosen.scores, s.initial
    fit = s.rounds[0].film_scale_fit
    assert len(s.rounds) == 2 and fit is not None and fit["rms_after"] <= fit["rms_before"]
    # the painted choice beats spraying nothing and the initial raster, and paints the
    # target's region better than the raster does
    assert c.painted_f1 < 0.8 * min(s.nothing_f1, i.painted_f1)
    assert c.painted_iou > i.painted_iou
    assert s.chosen.passes_used == (True,)
    assert s.repeat_f1 < s.nothing_f1 and s.ratio_to_repeat > 0
    assert load_capture(tmp_path / "one" / "target").meta.extra["booth"]["stream"] == "target"
    for name in ("target", "painted-initial", "painted-chosen-2", "painted-repeat"):
        assert (tmp_path / "one" / name / "truth.npz").is_file()
    assert json.loads((tmp_path / "one" / "closed_loop.json").read_text())["case"] == "one"
