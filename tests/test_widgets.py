"""The meshcat adapter (widgets/viewer.py, widgets/server.py) and the trajectory editor (widgets/state.py,
widgets/scene.py, widgets/editor.py).

Scene functions and callbacks run against a RecordingWindow (what would be sent, in order) or
against a real loopback meshcat server; the editor's widgets are driven by setting their values,
which runs the same observe callbacks as a person dragging them.
"""
from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from factories import linear_model

from spcp._plumbing.errors import InputError
from spcp.ingest.clouds import Cloud
from spcp.planning.case import Part, PathOptions
from widgets import viewer as V
from widgets.editor import TrajectoryEditor
from widgets.scene import draw_scene, gun_pose, view_colors
from widgets.server import RecordingWindow
from widgets.files import controls_path, export_trajectory, load_trajectory
from widgets.state import EditorCase, EditState, History, set_control


# --------------------------------------------------------------------------------------------
# A small case: a tilted plate, a linear color model, a raster with 6 control points
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def plate_case():
    from spcp.booth.workpieces import plate
    from spcp.physics.guns import BetaGun
    from spcp.planning.objective import Bounds, ColorObjective, PaintPass
    from spcp.planning.raster import ControlPath, slice_cloud

    wp = plate(cells=24)
    pts, nrm = wp.points_m, wp.normals
    base = np.full((len(pts), 3), 0.85)
    u = (pts - wp.center_m) @ wp.axes[:, 0]
    target = np.where((u < 0)[:, None], [0.8, 0.1, 0.1], base)  # left half red
    gun = BetaGun(rate_um_s=30.0, radius_m=0.04, height_m=0.15)
    path = ControlPath(slice_cloud(pts, nrm, spacing_m=0.04, step_m=0.006), 6)
    bounds = Bounds(height_m=(0.08, 0.25), speed_m_s=(0.05, 0.5))
    obj = ColorObjective(linear_model(), pts, nrm, base, target, [PaintPass("red", path, gun)], bounds,
                         show_progress=False)
    case = EditorCase(obj, path.pack(0.15, 0.2, 1.0), paint_options=["red", "blue"],
                      faces=wp.triangles, name="plate")
    return case


@pytest.fixture
def editor(plate_case, tmp_path):
    ed = TrajectoryEditor(plate_case, viewer=V.Viewer(RecordingWindow()), workdir=tmp_path)
    yield ed
    ed.close()


@pytest.fixture
def live():
    viewer = V.get_viewer()
    yield viewer
    V.stop_viewer()


def _commands(viewer, since: int = 0) -> list[tuple[str, str]]:
    return [(c["type"], c["path"]) for c in viewer.window.commands[since:]]


# --------------------------------------------------------------------------------------------
# The adapter
# --------------------------------------------------------------------------------------------
def test_server_listens_on_loopback_only_and_stops(live) -> None:
    import psutil

    pid = V.server_pid()
    listening = [c for c in psutil.Process(pid).net_connections(kind="inet")
                 if c.status == psutil.CONN_LISTEN]
    assert len(listening) >= 2  # zmq and the web server
    assert {c.laddr.ip for c in listening} == {"127.0.0.1"}
    assert live.url.startswith("http://127.0.0.1:")
    page = urllib.request.urlopen(live.url, timeout=10).read().decode()
    assert "main.min.js" in page
    assert V.get_viewer() is live  # one viewer per kernel
    V.stop_viewer()
    assert V.server_pid() is None and not psutil.pid_exists(pid)


def test_server_ends_when_its_kernel_is_killed() -> None:
    import psutil

    code = ("import os, signal, sys\nfrom widgets import viewer\nviewer.get_viewer()\n"
            "print(viewer.server_pid(), flush=True)\nos.kill(os.getpid(), signal.SIGKILL)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10
    while psutil.pid_exists(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not psutil.pid_exists(pid), "the orphaned meshcat server kept running"


def test_dead_server_times_out_and_is_replaced(live) -> None:
    import psutil

    live.window._socket.setsockopt(__import__("zmq").RCVTIMEO, 500)
    psutil.Process(V.server_pid()).kill()
    with pytest.raises(RuntimeError, match="did not answer"):
        live.points("p", np.zeros((3, 3)), (1.0, 0.0, 0.0))
    fresh = V.get_viewer()
    assert fresh is not live
    fresh.points("p", np.zeros((3, 3)), (1.0, 0.0, 0.0))


def test_point_cloud_is_cleared_first_and_packed_float32() -> None:
    import umsgpack

    v = V.Viewer(RecordingWindow())
    n0 = len(v.window.commands)
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3))
    colors = rng.uniform(-0.2, 1.2, size=(50, 3))  # out of range: clipped
    v.points("cloud", pts, colors, size_m=0.003)
    assert _commands(v, n0) == [("delete", "/meshcat/spcp/cloud"),
                                ("set_object", "/meshcat/spcp/cloud")]
    geom = v.window.commands[-1]["object"]["geometries"][0]["data"]["attributes"]
    for key, want in (("position", pts), ("color", np.clip(colors, 0, 1))):
        attr = geom[key]
        assert attr["type"] == "Float32Array" and attr["itemSize"] == 3
        ext = attr["array"]
        assert isinstance(ext, umsgpack.Ext)
        got = np.frombuffer(ext.data, dtype=np.float32).reshape(-1, 3)  # point after point
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    mat = v.window.commands[-1]["object"]["materials"][0]
    assert mat["vertexColors"] == 2 and mat["size"] == pytest.approx(0.003)


def test_mesh_uses_vertex_colors_and_rejects_bad_input() -> None:
    v = V.Viewer(RecordingWindow())
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    v.mesh("m", verts, [[0, 1, 2]], np.eye(3))
    cmd = v.window.commands[-1]
    assert cmd["object"]["materials"][0]["vertexColors"] == 2
    assert [c["type"] for c in v.window.commands[-2:]] == ["delete", "set_object"]
    with pytest.raises(ValueError):
        v.mesh("m", verts, [[0, 1, 3]], np.eye(3))
    with pytest.raises(ValueError):
        v.points("p", np.zeros((4, 2)), (1, 1, 1))
    with pytest.raises(ValueError):
        v.points("p", np.zeros((4, 3)), np.zeros((3, 3)))


def test_pose_matrix_matches_meshcat_transformations() -> None:
    from meshcat import transformations as tf

    rng = np.random.default_rng(2)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p = rng.normal(size=(5, 3))
    m = V.pose_matrix(p, q)
    for i in range(5):
        want = tf.quaternion_matrix(q[i])  # (w, x, y, z) too
        want[:3, 3] = p[i]
        np.testing.assert_allclose(m[i], want, atol=1e-12)


def test_cone_apex_at_origin_opening_along_z() -> None:
    v = V.Viewer(RecordingWindow())
    v.cone("gun", length_m=0.2, radius_m=0.05)
    cyl = next(c for c in v.window.commands if c["type"] == "set_object"
               and c["path"].endswith("/cone"))["object"]["geometries"][0]
    assert cyl["radiusTop"] == 0.0 and cyl["radiusBottom"] == 0.05 and cyl["height"] == 0.2
    t = next(c for c in v.window.commands if c["type"] == "set_transform"
             and c["path"].endswith("/cone"))
    m = np.array(t["matrix"]).reshape(4, 4).T  # meshcat sends column-major
    apex, base = m @ [0, 0.1, 0, 1], m @ [0, -0.1, 0, 1]  # three.js: top at +h/2
    np.testing.assert_allclose(apex[:3], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(base[:3], [0, 0, 0.2], atol=1e-12)


def test_static_html_standalone_and_saved_atomically(live, tmp_path) -> None:
    live.points("cloud", np.random.default_rng(0).normal(size=(100, 3)), (0.2, 0.4, 0.6))
    html = live.static_html()
    assert "<html>" in html and "MeshCat.Viewer" in html and "handle_command_bytearray" in html
    out = live.save_html(tmp_path / "scene.html")
    assert out.read_text() == html
    assert [p.name for p in tmp_path.iterdir()] == ["scene.html"]  # no temporary left


def test_requests_from_two_threads_are_serialized(live) -> None:
    errors = []

    def draw(name: str) -> None:
        try:
            for i in range(30):
                live.points(name, np.full((20, 3), i, float), (1.0, 0.5, 0.0))
        except Exception as e:  # noqa: BLE001 - collected for the assertion
            errors.append(e)

    threads = [threading.Thread(target=draw, args=(f"t{i}",)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors
    live.points("after", np.zeros((2, 3)), (0, 0, 0))  # the socket still answers in turn


# --------------------------------------------------------------------------------------------
# State and history
# --------------------------------------------------------------------------------------------
def test_set_control_clips_into_bounds_and_leaves_the_old_state(plate_case) -> None:
    obj = plate_case.objective
    s0 = plate_case.initial_state()
    s1 = set_control(s0, "height", 2, 10.0, obj.xl, obj.xu)
    assert s1.value("height", 2) == obj.bounds.height_m[1]
    assert s0.value("height", 2) == pytest.approx(0.15)
    s2 = set_control(s1, "confidence", 5, -3.0, obj.xl, obj.xu)
    assert s2.value("confidence", 5) == 0.0
    assert np.array_equal(np.delete(s2.x, [2, 17]), np.delete(s0.x, [2, 17]))
    with pytest.raises(ValueError):
        set_control(s0, "height", 6, 0.1, obj.xl, obj.xu)
    with pytest.raises(ValueError):
        set_control(s0, "angle", 0, 0.1, obj.xl, obj.xu)
    with pytest.raises(ValueError):
        s0.x[0] = 1.0  # states are immutable


def test_history_merges_a_drag_and_undoes_step_by_step() -> None:
    s = [EditState(np.full(6, float(i)), "red") for i in range(5)]
    h = History(s[0])
    h.push(s[1], key=("height", 1))
    h.push(s[2], key=("height", 1))  # same slider: one undo step
    h.push(s[3], key=("speed", 1))
    assert len(h) == 3
    assert h.push(s[3]).same(s[3]) and len(h) == 3  # no-op
    assert h.undo().same(s[2])
    assert h.undo().same(s[0])
    assert not h.can_undo and h.undo().same(s[0])
    h.push(s[4])
    assert h.reset().same(s[0]) and len(h) == 3  # reset is itself undoable
    assert h.undo().same(s[4])


# --------------------------------------------------------------------------------------------
# Evaluation and scene
# --------------------------------------------------------------------------------------------
def test_evaluation_is_the_optimizers_objective(plate_case) -> None:
    obj = plate_case.objective
    rng = np.random.default_rng(3)
    x = obj.xl + rng.random(obj.n_var) * (obj.xu - obj.xl)
    ev = plate_case.evaluate(EditState(x, "red"))
    np.testing.assert_allclose([ev.f1, ev.f2_s], obj.evaluate(x[None])[0], rtol=1e-12)
    t, colors, _ = obj.simulate(x[None])
    np.testing.assert_array_equal(ev.thickness_um, t[0, 0])
    np.testing.assert_array_equal(ev.colors, colors[0])
    assert len(ev.motions[0]) == len(plate_case.path().raster.s_m)


def test_other_paint_matches_a_freshly_built_objective(plate_case) -> None:
    from spcp.planning.objective import ColorObjective, PaintPass

    obj = plate_case.objective
    fresh = ColorObjective(obj.model, obj.points_m, obj.normals, obj.base_rgb, obj.target_rgb,
                           [PaintPass("blue", plate_case.path(), plate_case.gun())], obj.bounds,
                           show_progress=False)
    x = plate_case.x0.copy()
    x[:6] = np.linspace(0.09, 0.2, 6)
    ev = plate_case.evaluate(EditState(x, "blue"))
    np.testing.assert_allclose([ev.f1, ev.f2_s], fresh.evaluate(x[None])[0], rtol=1e-6)
    assert plate_case.for_paints(["blue"]).tables[0] is obj.tables[0]  # the table is shared


# --------------------------------------------------------------------------------------------
# The editor sprays with the model's gun (gun.json), never a default one (issue 14)
# --------------------------------------------------------------------------------------------
_GUN = {"model": "beta", "rate_um_s": 30.0, "radius_m": 0.04, "height_m": 0.15, "beta": 2.0}


@pytest.fixture(scope="module")
def plate_model(tmp_path_factory):
    """A model folder whose gun.json records the plate's gun for captures c1 and c2, and the
    plate problem's inputs."""
    from spcp.booth.workpieces import plate
    from spcp.models.gun import write_model_gun

    folder = tmp_path_factory.mktemp("editor-model") / "model"
    linear_model().save(folder)
    write_model_gun(folder, {"captures": {c: {"gun": _GUN} for c in ("c1", "c2")}})
    wp = plate(cells=16)
    base = np.full((len(wp.points_m), 3), 0.85)
    target = np.where(((wp.points_m - wp.center_m) @ wp.axes[:, 0] < 0)[:, None],
                      [0.8, 0.1, 0.1], base)
    return folder, (Part(wp.points_m, wp.normals, base), Cloud(wp.points_m, target), "red")


def _model_case(folder, inputs, **kw):
    from spcp.planning.objective import Bounds

    return EditorCase.from_model(folder, *inputs, bounds=Bounds(height_m=(0.08, 0.25),
                                 speed_m_s=(0.05, 0.5)),
                                 path=PathOptions(n_control=4, spacing_m=0.04, step_m=0.006),
                                 show_progress=False, **kw)


def test_editor_gun_is_the_models_gun_json(plate_model) -> None:
    from spcp.models.gun import resolve_gun
    from spcp.physics.guns import gun_to_dict

    folder, inputs = plate_model
    case = _model_case(folder, inputs, start=lambda path, x: np.where(x > 0, x, 0.0))
    assert gun_to_dict(case.gun()) == gun_to_dict(resolve_gun(folder)) == _GUN
    assert all(gun_to_dict(p.gun) == _GUN for p in case.objective.passes)
    assert case.gun_source == "the model's own gun (model/gun.json)"
    # the evaluation sprays with that gun: a fresh objective with it agrees exactly
    from spcp.planning.objective import ColorObjective, PaintPass

    obj = case.objective
    fresh = ColorObjective(obj.model, obj.points_m, obj.normals, obj.base_rgb, obj.target_rgb,
                           [PaintPass("red", case.path(), resolve_gun(folder))], obj.bounds,
                           show_progress=False)
    assert np.array_equal(fresh.evaluate(case.x0[None]), obj.evaluate(case.x0[None]))


def test_editor_gun_override_wins(plate_model, tmp_path) -> None:
    from spcp.physics.guns import gun_to_dict

    folder, inputs = plate_model
    other = dict(_GUN, radius_m=0.05, rate_um_s=20.0)
    (tmp_path / "g.json").write_text(json.dumps({"gun": other}))
    case = _model_case(folder, inputs, gun=str(tmp_path / "g.json"))
    assert gun_to_dict(case.gun()) == other
    assert case.gun_source == f"the gun file {tmp_path / 'g.json'}"
    by_id = _model_case(folder, inputs, gun="c2")
    assert gun_to_dict(by_id.gun()) == _GUN  # a capture id
    # in words, without command-line flags
    assert by_id.gun_source == "the model's calibrated gun of capture c2 (model/gun.json)"
    assert "--" not in by_id.gun_source


def test_editor_refuses_a_model_without_gun_json_or_with_mixed_guns(plate_model,
                                                                     tmp_path) -> None:
    from spcp.models.gun import write_model_gun

    _, inputs = plate_model
    bare = tmp_path / "bare"
    linear_model().save(bare)
    with pytest.raises(InputError) as e:
        _model_case(bare, inputs)
    # the library names its parameter (the CLI maps it to --gun: tests/test_model_gun.py)
    assert "has no gun.json" in str(e.value) and e.value.path == "gun"
    mixed = tmp_path / "mixed"
    linear_model().save(mixed)
    write_model_gun(mixed, {"captures": {"a": {"gun": _GUN},
                                         "b": {"gun": dict(_GUN, radius_m=0.06)}}})
    with pytest.raises(InputError) as e:
        _model_case(mixed, inputs)
    assert "different guns" in str(e.value) and e.value.path == "gun"
    assert _model_case(mixed, inputs, gun="b").gun().radius_m == 0.06  # naming one resolves it


def test_view_colors(plate_case) -> None:
    obj = plate_case.objective
    ev = plate_case.evaluate(plate_case.initial_state())
    np.testing.assert_allclose(view_colors(plate_case, ev, "base"), obj.base_rgb, atol=1e-6)
    np.testing.assert_allclose(view_colors(plate_case, ev, "target"), obj.target_rgb, atol=1e-6)
    assert view_colors(plate_case, ev, "predicted") is ev.colors
    for view, values in (("error", np.linalg.norm(ev.colors - obj.target_rgb, axis=1)),
                         ("thickness", ev.thickness_um)):
        c = view_colors(plate_case, ev, view)
        assert c.shape == (len(obj.points_m), 3) and c.dtype == np.float32
        lum = c @ [0.2126, 0.7152, 0.0722]  # magma and viridis brighten with the value
        lo, hi = np.argmin(values), np.argmax(values)
        assert lum[hi] > lum[lo]
    with pytest.raises(ValueError):
        view_colors(plate_case, ev, "nope")


def test_draw_scene_sends_each_part_once_cleared(plate_case) -> None:
    v = V.Viewer(RecordingWindow())
    ev = plate_case.evaluate(plate_case.initial_state())
    n0 = len(v.window.commands)
    draw_scene(v, plate_case, ev, "predicted", selected=2, create=True)
    cmds = _commands(v, n0)
    for part in ("workpiece", "path", "control_points", "gun"):
        path = f"/meshcat/spcp/{part}"
        i = cmds.index(("delete", path))
        assert any(t == "set_object" and p.startswith(path) for t, p in cmds[i + 1:])
    assert cmds[-1][0] == "set_animation"
    path_obj = next(c for c in v.window.commands[n0:] if c["path"] == "/meshcat/spcp/path"
                    and c["type"] == "set_object")
    assert path_obj["object"]["object"]["type"] == "LineSegments"


def test_gun_pose_follows_the_pass(plate_case) -> None:
    ev = plate_case.evaluate(plate_case.initial_state())
    traj = ev.motions[0]
    for i in (0, len(traj) // 2, len(traj) - 1):
        m = gun_pose(traj, traj.t_s[i])
        np.testing.assert_allclose(m[:3, 3], traj.position_m[i], atol=1e-9)
        np.testing.assert_allclose(m[:3, 2], traj.direction()[i], atol=1e-6)  # tool +z


# --------------------------------------------------------------------------------------------
# The panel
# --------------------------------------------------------------------------------------------
def test_slider_edit_updates_labels_scene_and_history(editor, plate_case) -> None:
    assert "f1 color RMSE" in editor.f1_label.value and len(editor.f_history) == 1
    n0 = len(editor.viewer.window.commands)
    f1_before = editor.f1_label.value
    editor.point.value = 3
    editor.height.value = 90.0  # mm
    assert editor.state.value("height", 2) == pytest.approx(0.090)
    ev = plate_case.evaluate(editor.state)
    assert f"f1 color RMSE to the target: <b>{ev.f1:.4f}</b>" in editor.f1_label.value
    assert editor.f1_label.value != f1_before and "RGB in 0..1" in editor.f1_label.value
    assert editor.evaluation.f1 == ev.f1 and len(editor.history) == 2
    assert ("set_object", "/meshcat/spcp/workpiece") in _commands(editor.viewer, n0)
    editor.height.value = 100.0  # the same drag: still one undo step
    assert len(editor.history) == 2 and len(editor.f_history) == 3
    assert bytes(editor.plot.value).startswith(b"\x89PNG")
    assert editor.last_error is None


def test_undo_and_reset_move_the_sliders_back(editor) -> None:
    editor.point.value = 2
    editor.speed.value = 300.0
    editor.confidence.value = 0.0
    assert editor.state.value("confidence", 1) == 0.0
    editor.undo_button.click()
    assert editor.confidence.value == 100 and editor.speed.value == pytest.approx(300.0)
    editor.reset_button.click()
    assert editor.state.same(editor.case.initial_state())
    assert editor.speed.value == pytest.approx(200.0)
    editor.undo_button.click()  # undo the reset
    assert editor.speed.value == pytest.approx(300.0)
    assert editor.last_error is None


def test_paint_view_and_time(editor, plate_case) -> None:
    editor.paint.value = "blue"
    assert editor.evaluation.f1 == plate_case.evaluate(EditState(plate_case.x0, "blue")).f1
    n0 = len(editor.viewer.window.commands)
    editor.view.value = "error"
    assert _commands(editor.viewer, n0) == [("delete", "/meshcat/spcp/workpiece"),
                                             ("set_object", "/meshcat/spcp/workpiece")]
    assert "linear-gradient" in editor.legend.value
    n0 = len(editor.viewer.window.commands)
    editor.time.value = 100
    cmd, shown = editor.viewer.window.commands[n0:]
    assert cmd["type"] == "set_transform" and cmd["path"] == "/meshcat/spcp/gun"
    # the cone shows once the time leaves the start (at t = 0 it would cover the part's end)
    assert (shown["type"], shown["property"], shown["value"]) == ("set_property", "visible", True)
    traj = editor.evaluation.motions[0]
    t_mid = 0.5 * (traj.t_s[0] + traj.t_s[-1])
    m = np.array(cmd["matrix"]).reshape(4, 4).T
    np.testing.assert_allclose(m[:3, 3], gun_pose(traj, t_mid)[:3, 3], atol=1e-9)
    assert editor.last_error is None


def test_gun_never_on_still_draws_but_does_not_export(editor, tmp_path) -> None:
    for k in range(1, 7):
        editor.point.value = k
        editor.confidence.value = 0.0
    assert editor.evaluation.f2_s == 0.0 and not editor.evaluation.gun_ever_on()
    assert editor.last_error is None
    assert editor.export(tmp_path / "t.csv") is None
    assert "never on" in editor.status.value and not (tmp_path / "t.csv").exists()


def test_export_and_load_round_trip(editor, plate_case, tmp_path) -> None:
    from spcp.physics.trajectory import Trajectory

    editor.point.value = 4
    editor.height.value = 120.0
    editor.speed.value = 150.0
    editor.confidence.value = 20  # %
    edited = editor.state
    path = editor.export(tmp_path / "out" / "trajectory.csv")
    assert path is not None and Trajectory.from_csv(path).on.sum() > 0
    assert json.loads(controls_path(path).read_text())["format"] == "spcp-controls/1"
    editor.reset_button.click()
    assert editor.load(path) is not None and editor.state.same(edited)
    # without the sidecar the controls are fitted from the CSV
    controls_path(path).unlink()
    fitted = load_trajectory(plate_case, path, ("red",))
    k = plate_case.n_control()
    np.testing.assert_allclose(fitted.x[:k], edited.x[:k], atol=2e-3)  # heights, m
    np.testing.assert_allclose(fitted.x[k:2 * k], edited.x[k:2 * k], rtol=0.05)  # speeds
    on = plate_case.path().at_anchors
    assert np.mean(on(fitted.x[None])[2] == on(edited.x[None])[2]) > 0.95


def test_export_refuses_a_capture_folder_and_load_reports_bad_files(editor, tmp_path) -> None:
    cap = tmp_path / "capture"
    cap.mkdir()
    (cap / "capture.json").write_text("{}")
    assert editor.export(cap / "trajectory.csv") is None
    assert "is a capture" in editor.status.value and not (cap / "trajectory.csv").exists()
    with pytest.raises(InputError):
        export_trajectory(editor.case, editor.state, cap / "trajectory.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,1,2\n")
    state = editor.state
    assert editor.load(bad) is None and str(bad) in editor.status.value
    assert editor.load(tmp_path / "missing.csv") is None
    assert editor.state.same(state)
    # a trajectory of another part
    from spcp.physics.trajectory import Trajectory
    far = Trajectory.from_axis([0.0, 1.0, 2.0], [[5, 5, 5], [5.1, 5, 5], [5.2, 5, 5]],
                               [[0, 0, 1]] * 3, [1, 1, 0])
    far.to_csv(tmp_path / "far.csv")
    assert editor.load(tmp_path / "far.csv") is None and "raster" in editor.status.value


def test_optimize_then_adopt(editor) -> None:
    editor.optimize(2)
    X, F, paints = editor.front
    assert paints == editor.state.paints and len(X) == len(editor.solutions.options) > 0
    assert np.all(np.diff(F[:, 0]) >= 0)
    assert "(chosen)" in editor.solutions.label
    editor.adopt(editor.solutions.value)
    np.testing.assert_array_equal(editor.state.x, X[editor.solutions.value])
    assert editor.evaluation.f1 == pytest.approx(F[editor.solutions.value, 0], rel=1e-9)
    editor.undo_button.click()
    assert editor.state.same(editor.case.initial_state())


def test_sliders_show_values_on_their_grid_and_keep_the_exact_state(editor) -> None:
    """An adopted solution's values lie between slider steps: the integer sliders (mm, mm/s,
    %) show them rounded to their step, the state keeps them exact, and the rounded value
    coming back from the browser is no edit. (A float slider in the browser snaps a value
    sent to it with a rounding error of its own and sends that back; measured in JupyterLab 4,
    it arrived late and edited the control point shown by then.)"""
    editor.optimize(2)
    editor.adopt(editor.solutions.value)
    adopted = editor.state
    n = len(editor.history)
    for k in range(1, editor.case.n_control() + 1):
        editor.point.value = k
        for w in (editor.height, editor.speed, editor.confidence):
            assert isinstance(w.value, int) and (w.value - w.min) % w.step == 0, w.description
        editor.height.set_state({"value": editor.height.value})  # as the browser sends it
        editor._on_slider("confidence", editor.confidence.value)
    assert editor.state.same(adopted) and len(editor.history) == n
    assert not np.allclose(adopted.x, np.round(adopted.x, 3))  # the values are off the grid
    assert editor.last_error is None


def test_callbacks_from_another_thread_and_errors_reported(editor, monkeypatch) -> None:
    t = threading.Thread(target=lambda: setattr(editor.height, "value", 200.0))
    t.start()
    t.join(30)
    assert editor.state.value("height", 0) == pytest.approx(0.2) and editor.last_error is None

    def broken(state):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(editor.case, "evaluate", broken)
    editor.height.value = 150.0  # must not raise out of the callback
    assert "ZeroDivisionError: boom" in editor.status.value
    assert "Traceback" in editor.last_error


def test_live_editor_updates_the_server_scene(plate_case, live) -> None:
    ed = TrajectoryEditor(plate_case, viewer=live)
    try:
        before = live.static_html()
        ed.point.value = 3
        ed.height.value = 80.0
        assert live.static_html() != before and ed.last_error is None
    finally:
        ed.close()
    assert V.server_pid() is not None  # a viewer passed in is not the editor's to stop


def test_close_stops_the_editors_own_server(plate_case) -> None:
    import ipywidgets

    other = ipywidgets.IntSlider()
    ed = TrajectoryEditor(plate_case)
    pid = V.server_pid()
    assert pid is not None and "127.0.0.1" in ed.view_html.value
    ed.close()
    assert V.server_pid() is None
    assert ed.height.comm is None and ed.widget.comm is None  # its widgets are closed
    assert other.comm is not None  # and only its own
    other.close()
    ed.close()  # twice is fine


# --------------------------------------------------------------------------------------------
# What a person sees: framing, background, scale, legend, labels, plot
# --------------------------------------------------------------------------------------------
def test_first_draw_frames_the_workpiece_on_a_neutral_background_with_a_scale(plate_case):
    from widgets.scene import SCALE_BAR_M, VIEW_DIR

    v = V.Viewer(RecordingWindow())
    ev = plate_case.evaluate(plate_case.initial_state())
    n0 = len(v.window.commands)
    draw_scene(v, plate_case, ev, "predicted", create=True, beside=False)
    cmds = v.window.commands[n0:]
    props = {(c["path"], c["property"]): c["value"] for c in cmds
             if c["type"] == "set_property"}
    top = props[("/Background", "top_color")]
    assert max(top) - min(top) < 0.05 and 0.3 < top[0] < 0.9     # grey, not the blue sky
    assert props[("/Cameras/default/rotated/<object>", "fov")] == 30.0
    cam = np.array(props[("/Cameras/default/rotated/<object>", "position")])
    # meshcat's rotated frame (x, y, z) = world (x, z, -y): the camera sits on the -y side
    # (toward the capturing camera), mostly square to the part
    world = np.array([cam[0], -cam[2], cam[1]])
    assert world[1] < 0 and abs(world[1]) > np.abs(world[[0, 2]]).max()
    extent = np.ptp(plate_case.objective.points_m, axis=0).max()
    assert 1.5 * extent < np.linalg.norm(cam) < 4 * extent
    bar = next(c for c in cmds if c["type"] == "set_object"
               and c["path"].startswith("/meshcat/spcp/scale_bar"))
    pos = np.frombuffer(bar["object"]["geometries"][0]["data"]["attributes"]["position"]
                        ["array"].data, dtype=np.float32).reshape(-1, 3)
    assert np.linalg.norm(pos[1] - pos[0]) == pytest.approx(SCALE_BAR_M, rel=1e-5)
    assert len(VIEW_DIR) == 3


def test_panel_legend_labels_and_plot(editor) -> None:
    legend = editor.scene_legend.value
    for words in ("gun on", "gun off", "control point", "being edited", "20 mm"):
        assert words in legend
    assert "RGB in 0..1" in editor.f1_label.value and "unpainted part" in editor.f1_label.value
    assert " s</b>" in editor.f2_label.value
    fig, ax, ax2, *_ = editor._figure
    for a in (ax, ax2):
        assert a.yaxis.get_major_formatter().get_useOffset() is False
    from widgets.scene import views_for
    # a dropdown: no cut button labels (this case has no spec, so no spec view)
    assert list(editor.view.options) == views_for(editor.case)
    assert "spec" not in editor.view.options


# --------------------------------------------------------------------------------------------
# Redo, and state that never goes stale (issue 23)
# --------------------------------------------------------------------------------------------
def test_history_redo() -> None:
    s = [EditState(np.full(6, float(i)), "red") for i in range(4)]
    h = History(s[0])
    h.push(s[1])
    h.push(s[2])
    assert not h.can_redo
    assert h.undo().same(s[1]) and h.can_redo
    assert h.redo().same(s[2]) and not h.can_redo
    assert h.redo().same(s[2])  # nothing to redo: no-op
    h.undo()
    h.push(s[3])  # a new step drops what could be redone
    assert not h.can_redo and h.redo().same(s[3])
    assert EditState(s[0].x, ("red",)).same(s[0])  # one paint name is one pass


def test_redo_button_brings_the_edit_back(editor) -> None:
    assert editor.redo_button.disabled
    editor.point.value = 2
    editor.height.value = 100.0
    edited = editor.state
    editor.undo_button.click()
    assert not editor.redo_button.disabled and editor.height.value == pytest.approx(150.0)
    editor.redo_button.click()
    assert editor.state.same(edited) and editor.height.value == pytest.approx(100.0)
    assert editor.redo_button.disabled and editor.last_error is None


def test_paint_switch_clears_the_solution_list(editor) -> None:
    editor.optimize(2)
    assert editor.solutions.options and not editor.adopt_button.disabled
    editor.paint.value = "blue"
    # the front was found for red: adopting from it now would show another f1 than listed
    assert editor.front is None and editor.solutions.options == ()
    assert editor.adopt_button.disabled
    state = editor.state
    editor.adopt(0)
    assert editor.state.same(state) and editor.state.paints == ("blue",)
    assert editor.progress.outputs == ()  # the color table's bar is gone once it is built
    editor.optimize(2)  # a new front for the new paint can be adopted
    X, F, paints = editor.front
    assert paints == ("blue",)
    editor.adopt(editor.solutions.value)
    assert editor.evaluation.f1 == pytest.approx(F[editor.solutions.value, 0], rel=1e-9)
    assert editor.progress.outputs == () and editor.last_error is None


def test_exported_line_clears_after_a_later_edit(editor, tmp_path) -> None:
    assert editor.export(tmp_path / "a.csv") is not None
    assert "exported" in editor.status.value
    editor.point.value = 2
    editor.height.value = 120.0
    assert editor.status.value == ""
    # an error stays until the next edit too, not longer
    assert editor.export(tmp_path / "a.txt") is None and "csv" in editor.status.value
    editor.height.value = 130.0
    assert editor.status.value == ""


def test_default_export_is_a_free_name_and_export_never_overwrites(plate_case, tmp_path) -> None:
    ed = TrajectoryEditor(plate_case, viewer=V.Viewer(RecordingWindow()), workdir=tmp_path)
    try:
        default = Path(ed.file.value)
        assert default.parent == tmp_path and default.name == "edited_trajectory.csv"
        first = ed.export()
        assert first == default
        saved = first.read_bytes(), controls_path(first).read_bytes()
        ed.point.value = 2
        ed.height.value = 100.0
        second = ed.export(first)  # the same name again: a new one is picked and said
        assert second.name == "edited_trajectory-2.csv" and "was kept" in ed.status.value
        assert (first.read_bytes(), controls_path(first).read_bytes()) == saved
        assert ed.file.value == str(second)
        with pytest.raises(InputError, match="already exists"):
            export_trajectory(ed.case, ed.state, first)
        assert export_trajectory(ed.case, ed.state, first, overwrite=True)[0] == first
        assert first.read_bytes() != saved[0]
    finally:
        ed.close()
    # a later editor (the next Run All) starts on a name nothing has written yet
    again = TrajectoryEditor(plate_case, viewer=V.Viewer(RecordingWindow()), workdir=tmp_path)
    try:
        assert Path(again.file.value).name == "edited_trajectory-3.csv"
        assert not Path(again.file.value).exists()
    finally:
        again.close()


# --------------------------------------------------------------------------------------------
# Every pass of a multi-paint case (issue 23)
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_pass_case():
    from spcp.booth.workpieces import plate
    from spcp.physics.guns import BetaGun
    from spcp.planning.objective import Bounds, ColorObjective, PaintPass
    from spcp.planning.raster import ControlPath, slice_cloud

    wp = plate(cells=24)
    pts, nrm = wp.points_m, wp.normals
    base = np.full((len(pts), 3), 0.85)
    u = (pts - wp.center_m) @ wp.axes[:, 0]
    target = np.where((u < 0)[:, None], [0.8, 0.1, 0.1], [0.1, 0.2, 0.8])
    gun = BetaGun(rate_um_s=30.0, radius_m=0.04, height_m=0.15)
    path = ControlPath(slice_cloud(pts, nrm, spacing_m=0.04, step_m=0.006), 6)
    obj = ColorObjective(linear_model(), pts, nrm, base, target,
                         [PaintPass("red", path, gun), PaintPass("blue", path, gun)],
                         Bounds(height_m=(0.08, 0.25), speed_m_s=(0.05, 0.5)),
                         show_progress=False)
    return EditorCase(obj, np.tile(path.pack(0.15, 0.2, 1.0), 2), faces=wp.triangles,
                      name="plate, two paints")


@pytest.fixture
def two_pass_editor(two_pass_case, tmp_path):
    ed = TrajectoryEditor(two_pass_case, viewer=V.Viewer(RecordingWindow()), workdir=tmp_path)
    yield ed
    ed.close()


def test_two_pass_evaluation_is_the_objective(two_pass_case) -> None:
    obj = two_pass_case.objective
    rng = np.random.default_rng(5)
    x = obj.xl + rng.random(obj.n_var) * (obj.xu - obj.xl)
    ev = two_pass_case.evaluate(EditState(x, ("red", "blue")))
    np.testing.assert_allclose([ev.f1, ev.f2_s], obj.evaluate(x[None])[0], rtol=1e-12)
    t, colors, _ = obj.simulate(x[None])
    assert ev.layers_um.shape == (2, len(obj.points_m)) and len(ev.motions) == 2
    np.testing.assert_array_equal(ev.thickness_um, t[0, 0] + t[1, 0])
    assert two_pass_case.block(1) == {"start": 18, "n_control": 6}


def test_second_pass_is_editable(two_pass_editor, two_pass_case) -> None:
    ed = two_pass_editor
    assert ed.pass_select.layout.display is None and len(ed.pass_select.options) == 2
    assert "2 paint passes" in ed.title.value
    x0 = ed.state.x.copy()
    ed.pass_select.value = 1
    assert ed.paint.value == "blue"
    ed.point.value = 3
    ed.height.value = 100.0
    changed = np.flatnonzero(ed.state.x != x0)
    assert list(changed) == [18 + 2]                      # pass 2's third height only
    assert ed.state.value("height", 2, **two_pass_case.block(1)) == pytest.approx(0.1)
    ed.confidence.value = 0.0
    assert ed.state.x[18 + 12 + 2] == 0.0
    obj = two_pass_case.objective
    assert ed.evaluation.f1 == pytest.approx(obj.evaluate(ed.state.x[None])[0, 0], rel=1e-12)
    # the sliders follow the pass: pass 1's third point is untouched
    ed.pass_select.value = 0
    assert ed.height.value == pytest.approx(150.0) and ed.paint.value == "red"
    ed.undo_button.click()
    ed.undo_button.click()
    assert ed.state.same(two_pass_case.initial_state()) and ed.last_error is None


def test_second_pass_paint_switch_matches_a_fresh_objective(two_pass_editor,
                                                            two_pass_case) -> None:
    from spcp.planning.objective import ColorObjective, PaintPass

    ed = two_pass_editor
    ed.pass_select.value = 1
    ed.paint.value = "red"
    assert ed.state.paints == ("red", "red")
    obj = two_pass_case.objective
    fresh = ColorObjective(obj.model, obj.points_m, obj.normals, obj.base_rgb, obj.target_rgb,
                           [PaintPass(p, two_pass_case.path(j), two_pass_case.gun(j))
                            for j, p in enumerate(("red", "red"))], obj.bounds,
                           show_progress=False)
    assert ed.evaluation.f1 == pytest.approx(fresh.evaluate(ed.state.x[None])[0, 0], rel=1e-6)
    assert ed.pass_select.label == "2: red" and ed.last_error is None


def test_two_pass_export_load_and_optimize(two_pass_editor, two_pass_case, tmp_path) -> None:
    ed = two_pass_editor
    ed.pass_select.value = 1
    ed.point.value = 4
    ed.height.value = 120.0
    ed.speed.value = 150.0
    edited = ed.state
    first = ed.export(tmp_path / "out" / "trajectory.csv")
    assert first.name == "trajectory.csv"
    assert (tmp_path / "out" / "trajectory_pass2.csv").is_file()
    side = json.loads(controls_path(first).read_text())
    assert side["paints"] == ["red", "blue"] and len(side["x"]) == 36
    ed.reset_button.click()
    assert ed.load(first) is not None and ed.state.same(edited)
    controls_path(first).unlink()  # without the sidecar: both passes fitted from their CSVs
    fitted = load_trajectory(two_pass_case, first)
    np.testing.assert_allclose(fitted.x[18:24], edited.x[18:24], atol=2e-3)  # pass 2 heights
    np.testing.assert_allclose(fitted.x[:6], edited.x[:6], atol=2e-3)
    ed.optimize(2)
    X, F, paints = ed.front
    assert X.shape[1] == 36 and paints == ("red", "blue")
    ed.adopt(ed.solutions.value)
    assert ed.evaluation.f1 == pytest.approx(F[ed.solutions.value, 0], rel=1e-9)


# --------------------------------------------------------------------------------------------
# The view: framing, following the edited point, the target beside, the cone
# --------------------------------------------------------------------------------------------
def _projected(viewer, points_m):
    """Normalized device coordinates (x, y) of points under the viewer's last framing."""
    cam = viewer.camera
    q = (points_m - cam["centre_m"]) @ V.CAMERA_TO_WORLD.T
    u = cam["view_dir"]
    fwd = -u
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    depth = cam["distance_m"] - q @ u
    tan_v = np.tan(np.radians(cam["fov_deg"]) / 2)
    return (q @ right) / depth / (tan_v * cam["aspect"]), (q @ up) / depth / tan_v


def test_frame_fits_the_points_tightly_in_the_aspect() -> None:
    rng = np.random.default_rng(7)
    pts = rng.normal(size=(200, 3)) * [0.1, 0.02, 0.03] + [0.0, 0.1, 0.4]
    for aspect in (0.75, 4 / 3, 2.0):
        v = V.Viewer(RecordingWindow())
        v.frame(pts, view_dir=(0.15, -1.0, 0.35), fov_deg=30.0, aspect=aspect, margin=0.1)
        x, y = _projected(v, pts)
        edge = np.maximum(np.abs(x), np.abs(y))
        assert edge.max() == pytest.approx(0.9, abs=1e-9)   # inside, touching the margin
        assert v.in_view(pts) and not v.in_view(pts.mean(0) + [1.0, 0.0, 0.0])
        assert v.in_view(pts, margin=0.09) and not v.in_view(pts, margin=0.11)


def test_reframe_and_follow_keep_the_edited_point_in_view(editor) -> None:
    from widgets.scene import frame_points

    ed = editor
    ed.beside.value = False              # framed on the part alone
    ed.point.value = 3
    hi = ed.case.objective.bounds.height_m[1]
    x = ed.state.x.copy()
    x[2] = hi
    knot = ed.case.knot_positions(x)[2]
    assert not ed.viewer.in_view(knot)   # the part's framing does not show it raised
    ed.follow.value = False
    ed.height.value = 1e3 * hi
    assert not ed.viewer.in_view(knot)
    ed.reframe_button.click()            # the part, the path and every control point
    assert ed.viewer.in_view(frame_points(ed.case, ed.evaluation, beside=True, pass_index=0))
    ed.undo_button.click()
    ed._on_beside({"new": False})        # back to the part's framing
    assert not ed.viewer.in_view(knot)
    ed.follow.value = True
    ed.height.value = 1e3 * hi
    assert ed.viewer.in_view(knot) and ed.viewer.in_view(ed.case.objective.points_m)
    assert ed.last_error is None


def test_follow_reframes_a_point_on_the_frames_edge(editor) -> None:
    from widgets.editor import FOLLOW_MARGIN

    ed = editor
    ed.beside.value = False
    ed.point.value = 3
    ed.height.value = 1e3 * ed.case.objective.bounds.height_m[1]   # followed: in view
    knot = ed.case.knot_positions(ed.state.x)[2]
    # a framing with the raised point on its very edge (as a person's zoom may leave it)
    ed.viewer.frame(np.vstack([ed.case.objective.points_m, knot[None]]),
                    view_dir=ed.viewer.camera["view_dir"], fov_deg=ed.viewer.camera["fov_deg"],
                    aspect=ed.viewer.camera["aspect"], margin=0.005)
    assert ed.viewer.in_view(knot) and not ed.viewer.in_view(knot, margin=FOLLOW_MARGIN)
    ed.speed.value = ed.speed.value - 10         # an edit that leaves the point where it is
    np.testing.assert_allclose(ed.case.knot_positions(ed.state.x)[2], knot)
    assert ed.viewer.in_view(knot, margin=FOLLOW_MARGIN)   # reframed: well inside again
    assert ed.last_error is None


def test_target_copy_beside_the_part_and_the_cone_hidden_at_the_start(plate_case) -> None:
    from widgets.scene import beside_offset_m

    v = V.Viewer(RecordingWindow())
    ev = plate_case.evaluate(plate_case.initial_state())
    draw_scene(v, plate_case, ev, "predicted", create=True)
    cmds = v.window.commands
    copy = next(c for c in cmds if c["type"] == "set_object"
                and c["path"] == "/meshcat/spcp/target_beside")
    geom = copy["object"]["geometries"][0]["data"]["attributes"]
    pos = np.frombuffer(geom["position"]["array"].data, np.float32).reshape(-1, 3)
    np.testing.assert_allclose(pos, plate_case.objective.points_m + beside_offset_m(plate_case),
                               atol=1e-6)
    col = np.frombuffer(geom["color"]["array"].data, np.float32).reshape(-1, 3)
    np.testing.assert_allclose(col, plate_case.objective.target_rgb, atol=1e-6)
    off = np.linalg.norm(beside_offset_m(plate_case))
    assert off > np.ptp(plate_case.objective.points_m, axis=0).max() * 0.5  # not overlapping
    assert v.in_view(plate_case.objective.points_m + beside_offset_m(plate_case))
    vis = [c["value"] for c in cmds if c["type"] == "set_property"
           and c["path"] == "/meshcat/spcp/gun" and c["property"] == "visible"]
    assert vis == [False]


def test_beside_checkbox_removes_the_copy(editor) -> None:
    n0 = len(editor.viewer.window.commands)
    editor.beside.value = False
    assert ("delete", "/meshcat/spcp/target_beside") in _commands(editor.viewer, n0)
    assert "the target" not in editor.scene_legend.value
    editor.beside.value = True
    assert ("set_object", "/meshcat/spcp/target_beside") in _commands(editor.viewer, n0)
    assert "below it, the target" in editor.scene_legend.value or \
        "to the right of it, the target" in editor.scene_legend.value


# --------------------------------------------------------------------------------------------
# Words: the gun in rounded values with units, no command-line flags
# --------------------------------------------------------------------------------------------
def test_gun_text_rounds_with_units() -> None:
    import re

    from spcp.physics.guns import BetaGun, EllipticBetaGun
    from widgets.state import gun_text

    text = gun_text(BetaGun(rate_um_s=180.0, radius_m=0.020022964001978047, height_m=0.12))
    assert text == "beta cone, 180 µm/s, radius 20.0 mm, beta 2.00, at 120 mm"
    text = gun_text(EllipticBetaGun(rate_um_s=95.123456, radius_m=0.031234, radius_minor_m=0.0271,
                                    roll_deg=25.0123, height_m=0.1, beta=4.1923))
    assert not re.search(r"\d\.\d{3,}", text) and "roll 25.0°" in text and "mm" in text
    assert "knots" not in text and "()" not in text
    text = gun_text(EllipticBetaGun(rate_um_s=95.0, radius_m=0.031, radius_minor_m=0.027,
                                    roll_deg=25.0, height_m=0.1, beta=4.0,
                                    knots=(0.9, 0.7, 0.4)))
    assert "measured radial profile (3 knots)" in text and "0.9" not in text


def test_panel_words_have_no_cli_flags(editor) -> None:
    import re

    texts = [w.value for w in (editor.title, editor.gun_label, editor.f1_label,
                               editor.f2_label, editor.scene_legend) if w.value]
    for t in texts:
        assert "--" not in t, t
        assert not re.search(r"\d\.\d{5,}", re.sub(r"<[^>]+>", " ", t)), t


# --------------------------------------------------------------------------------------------
# Opening a part from the panel; painting it in the booth and scoring it (issue 23)
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def booth_capture(tmp_path_factory):
    from spcp.booth.generate import write_group

    return write_group("A", tmp_path_factory.mktemp("booth"), only=["1-2"], points=700)[0]


@pytest.fixture
def model_editor(plate_model, tmp_path):
    folder, inputs = plate_model
    ed = TrajectoryEditor(_model_case(folder, inputs), viewer=V.Viewer(RecordingWindow()),
                          workdir=tmp_path)
    yield ed
    ed.close()


def test_open_a_booth_capture_then_paint_it_in_the_booth_and_score(model_editor, booth_capture,
                                                                    tmp_path) -> None:
    from spcp.ingest.capture import load_capture
    from spcp.planning.score import score_capture

    ed = model_editor
    assert ed.booth_button.layout.display == "none"   # the plate is no booth part
    assert ed.paint_in_booth() is None and "booth" in ed.status.value
    ed.part_file.value = str(booth_capture)           # through the panel's box and button
    ed.open_button.click()
    cap = load_capture(booth_capture)
    assert ed.case.name == f"capture {cap.meta.id}", ed.status.value
    assert len(ed.case.objective.points_m) == len(cap.pre) and ed.last_error is None
    assert ed.state.paints == (cap.meta.paint,) and ed.booth_button.layout.display is None
    assert len(ed.history) == 1 and ed.f_history[-1][0] == ed.evaluation.f1
    assert ed.progress.outputs == ()
    painting = ed.paint_in_booth()
    assert painting is not None and painting.folder.parent == tmp_path / "booth-paintings"
    obj = ed.case.objective
    score = score_capture(painting.folder, obj.points_m, obj.target_rgb)
    assert painting.f1 == score["f1"] and painting.iou == score["iou"]
    assert painting.predicted_f1 == ed.evaluation.f1
    assert ed.view.value == "painted" and f"f1 {painting.f1:.4f}" in ed.painted_label.value
    # the painted view shows what the new capture measured, at the nearest captured point
    post = load_capture(painting.folder).post
    near = np.argmin(np.linalg.norm(post.points_m - obj.points_m[0], axis=1))
    np.testing.assert_allclose(painting.colors[0], post.colors[near], atol=1e-6)
    # a later edit: the painting is of an earlier trajectory and goes
    ed.point.value = 2
    ed.height.value = 100.0
    assert ed.painting is None and ed.painted_label.value == ""
    assert "painted" not in ed.view.options and ed.view.value == "predicted"
    again = ed.paint_in_booth()
    assert again.folder.name == "painted-2" and painting.folder.is_dir()  # never over one
    assert ed.last_error is None


def test_open_a_cloud_file_with_a_target(model_editor, booth_capture, tmp_path) -> None:
    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import save_cloud

    ed = model_editor
    cap = load_capture(booth_capture)
    save_cloud(tmp_path / "part.ply", cap.pre)
    save_cloud(tmp_path / "target.ply", cap.post)
    assert ed.open_part(tmp_path / "part.ply") is None
    assert "needs a target" in ed.status.value and ed.case.name == "workpiece"
    assert ed.open_part(tmp_path / "missing") is None and "no such" in ed.status.value
    assert ed.open_part(tmp_path / "part.ply", tmp_path / "target.ply") is not None
    assert ed.case.name == "part.ply" and ed.case.painter is None
    assert ed.booth_button.layout.display == "none"
    np.testing.assert_allclose(ed.case.objective.base_rgb, cap.pre.colors, atol=1e-6)
    assert ed.last_error is None


# --------------------------------------------------------------------------------------------
# Robot programs and the film-thickness spec in the editor (issue 22)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt,reader", [("ABB RAPID (.mod)", "rapid"),
                                        ("KUKA KRL (.src)", "krl")])
def test_editor_exports_robot_programs_that_read_back(editor, plate_case, tmp_path, fmt,
                                                      reader) -> None:
    from robot_programs import read_krl, read_rapid
    from test_export import check_round_trip

    from spcp.export import ExportOptions

    editor.point.value = 3
    editor.confidence.value = 20  # a gun-off span inside the pass
    editor.format.value = fmt
    editor.file.value = str(tmp_path / "edited.csv")  # the file box's suffix follows the format
    first = editor.export()
    suffix = ".mod" if reader == "rapid" else ".src"
    assert first == tmp_path / f"edited{suffix}" and first.is_file()
    traj = plate_case.trajectories(editor.state)[0]
    prog = (read_rapid if reader == "rapid" else read_krl)(first.read_text())
    opts = ExportOptions()
    err = check_round_trip(traj, prog, axis="z" if reader == "rapid" else "x",
                           standoff_mm=1e3 * opts.standoff_m,
                           approach_mm_s=1e3 * opts.approach_speed_m_s)
    assert err["pos_mm"] < 0.1 and err["angle_deg"] < 0.1 and err["speed"] < 0.01
    # a second export never replaces it; a KRL name stays an identifier (DEF = file name)
    second = editor.export()
    assert second == tmp_path / f"edited_2{suffix}" and first.read_text() != ""
    if reader == "krl":
        assert read_krl(second.read_text()).name.lower() == "edited_2"


def test_spec_view_is_offered_with_a_spec_and_classifies_the_predicted_film(plate_model,
                                                                             tmp_path) -> None:
    from spcp.planning.spec import CLASS_COLORS, IN_SPEC, OUTSIDE, TOO_THICK, TOO_THIN, FilmSpec
    from widgets.scene import views_for

    folder, inputs = plate_model
    plain = _model_case(folder, inputs)
    assert "spec" not in views_for(plain)
    x0 = plain.initial_state().x
    lo, hi = np.round(np.quantile(plain.objective.dry_film_um(x0[None])[0], [0.3, 0.8]), 1)
    case = _model_case(folder, inputs, specs=[FilmSpec(float(lo), float(hi), "part")])
    assert "spec" in views_for(case)
    ev = case.evaluate(case.initial_state())
    classes = case.objective.spec_classes(ev.state.x)
    film = case.objective.dry_film_um(ev.state.x[None])[0]
    # the classes follow the predicted dry film and the band (the whole part is the region)
    assert (classes != OUTSIDE).all()
    np.testing.assert_array_equal(classes == TOO_THIN, film < lo)
    np.testing.assert_array_equal(classes == TOO_THICK, film > hi)
    assert set(np.unique(classes).tolist()) == {TOO_THIN, IN_SPEC, TOO_THICK}
    np.testing.assert_allclose(view_colors(case, ev, "spec"), CLASS_COLORS[classes], atol=1e-6)
    ed = TrajectoryEditor(case, viewer=V.Viewer(RecordingWindow()), workdir=tmp_path)
    try:
        assert "spec" in ed.view.options
        ed.view.value = "spec"
        assert f"{lo:g}-{hi:g} µm" in ed.legend.value and "too thin" in ed.legend.value
    finally:
        ed.close()
