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


def test_new_base_case_paints_a_base_no_training_capture_has():
    from spcp.booth import protocols
    from spcp.experiments.closed_loop import NEW_BASE, loop_case

    case = loop_case("new-base")
    group, capture_id = case.workpiece
    assert group == "C" and NEW_BASE in protocols.C_TEST_BASES
    assert protocols.table_c().set_index("id").loc[capture_id, "base"] == NEW_BASE
    seen = {s.base for g in ("A", "B") for s in protocols.steps(g)}
    assert NEW_BASE not in seen and not any(NEW_BASE in b for b in seen)
    # the target's passes lie over the 14 cm plate of group C
    work = protocols.workpiece("C")
    for _, traj in case.passes:
        uv = (traj.position_m - work.center_m) @ work.axes[:, :2]
        assert (abs(uv) < 0.07).all()
    assert loop_case("one").workpiece == ("B", "2-1a")


@pytest.mark.slow
def test_closed_loop_new_base_writes_its_workpiece(tmp_path):
    from dataclasses import replace

    import numpy as np

    from spcp.experiments.closed_loop import LOOP_OPTIONS, build_model, run_case
    from spcp.ingest.capture import load_capture

    model = build_model(tmp_path, points=400, kind="lr", calibrate=False)
    options = replace(LOOP_OPTIONS, pop_size=8, n_gen=2, strategy="nsga", layouts=("raster",))
    s = run_case(tmp_path / "nb", model, "new-base", options, points=400)
    work = load_capture(next((tmp_path / "booth" / "C").glob("3-*")))
    # an orange-yellow plate, not the white one; the target was painted on it
    assert np.median(work.pre.colors, axis=0)[2] < 0.5 < np.median(work.pre.colors, axis=0)[0]
    target = load_capture(tmp_path / "nb" / "target")
    assert target.meta.extra["booth"]["group"] == "C" and s.case == "new-base"
    assert 0 < s.repeat_f1 < s.nothing_f1


def test_a_painting_is_replaced_only_when_it_is_the_loops_own(tmp_path):
    from spcp._plumbing.errors import InputError
    from spcp.experiments.closed_loop import remove_painting

    own = tmp_path / "painted-chosen-1"
    own.mkdir()
    (own / "capture.json").write_text(json.dumps({"id": "one-painted-chosen-1"}))
    (own / "truth.npz").write_bytes(b"")
    mine = tmp_path / "painted-initial"
    mine.mkdir()
    (mine / "capture.json").write_text(json.dumps({"id": "my-own-plate"}))
    (mine / "truth.npz").write_bytes(b"")
    with pytest.raises(InputError, match="never removed"):
        remove_painting(mine, "one-painted-initial")
    assert (mine / "capture.json").is_file()
    remove_painting(own, "one-painted-chosen-1")
    assert not own.exists()
    remove_painting(own, "one-painted-chosen-1")  # nothing there: nothing to do
