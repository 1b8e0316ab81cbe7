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
from widgets.state import (EditorCase, EditState, History, controls_path, export_trajectory,
                           load_trajectory, set_control)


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
    case = EditorCase(obj, path.pack(0.15, 0.2, 1.0), paints=["red", "blue"],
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
    assert len(ev.motion) == len(plate_case.path.raster.s_m)


def test_other_paint_matches_a_freshly_built_objective(plate_case) -> None:
    from spcp.planning.objective import ColorObjective, PaintPass

    obj = plate_case.objective
    fresh = ColorObjective(obj.model, obj.points_m, obj.normals, obj.base_rgb, obj.target_rgb,
                           [PaintPass("blue", plate_case.path, plate_case.gun)], obj.bounds,
                           show_progress=False)
    x = plate_case.x0.copy()
    x[:6] = np.linspace(0.09, 0.2, 6)
    ev = plate_case.evaluate(EditState(x, "blue"))
    np.testing.assert_allclose([ev.f1, ev.f2_s], fresh.evaluate(x[None])[0], rtol=1e-6)
    assert plate_case.for_paint("blue").tables[0] is obj.tables[0]  # the table is shared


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
    assert gun_to_dict(case.gun) == gun_to_dict(resolve_gun(folder)) == _GUN
    assert all(gun_to_dict(p.gun) == _GUN for p in case.objective.passes)
    assert case.gun_source.endswith("gun.json")
    # the evaluation sprays with that gun: a fresh objective with it agrees exactly
    from spcp.planning.objective import ColorObjective, PaintPass

    obj = case.objective
    fresh = ColorObjective(obj.model, obj.points_m, obj.normals, obj.base_rgb, obj.target_rgb,
                           [PaintPass("red", case.path, resolve_gun(folder))], obj.bounds,
                           show_progress=False)
    assert np.array_equal(fresh.evaluate(case.x0[None]), obj.evaluate(case.x0[None]))


def test_editor_gun_override_wins(plate_model, tmp_path) -> None:
    from spcp.physics.guns import gun_to_dict

    folder, inputs = plate_model
    other = dict(_GUN, radius_m=0.05, rate_um_s=20.0)
    (tmp_path / "g.json").write_text(json.dumps({"gun": other}))
    case = _model_case(folder, inputs, gun=str(tmp_path / "g.json"))
    assert gun_to_dict(case.gun) == other
    assert case.gun_source == f"the gun named {tmp_path / 'g.json'}"
    assert gun_to_dict(_model_case(folder, inputs, gun="c2").gun) == _GUN  # a capture id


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
    assert _model_case(mixed, inputs, gun="b").gun.radius_m == 0.06  # naming one resolves it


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
    traj = ev.motion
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
    assert editor.confidence.value == 1.0 and editor.speed.value == pytest.approx(300.0)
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
    (cmd,) = editor.viewer.window.commands[n0:]
    assert cmd["type"] == "set_transform" and cmd["path"] == "/meshcat/spcp/gun"
    traj = editor.evaluation.motion
    t_mid = 0.5 * (traj.t_s[0] + traj.t_s[-1])
    m = np.array(cmd["matrix"]).reshape(4, 4).T
    np.testing.assert_allclose(m[:3, 3], gun_pose(traj, t_mid)[:3, 3], atol=1e-9)
    assert editor.last_error is None


def test_gun_never_on_still_draws_but_does_not_export(editor, tmp_path) -> None:
    for k in range(1, 7):
        editor.point.value = k
        editor.confidence.value = 0.0
    assert editor.evaluation.f2_s == 0.0 and not editor.evaluation.gun_ever_on
    assert editor.last_error is None
    assert editor.export(tmp_path / "t.csv") is None
    assert "never on" in editor.status.value and not (tmp_path / "t.csv").exists()


def test_export_and_load_round_trip(editor, plate_case, tmp_path) -> None:
    from spcp.physics.trajectory import Trajectory

    editor.point.value = 4
    editor.height.value = 120.0
    editor.speed.value = 150.0
    editor.confidence.value = 0.2
    edited = editor.state
    path = editor.export(tmp_path / "out" / "trajectory.csv")
    assert path is not None and Trajectory.from_csv(path).on.sum() > 0
    assert json.loads(controls_path(path).read_text())["format"] == "spcp-controls/1"
    editor.reset_button.click()
    assert editor.load(path) is not None and editor.state.same(edited)
    # without the sidecar the controls are fitted from the CSV
    controls_path(path).unlink()
    fitted = load_trajectory(plate_case, path, "red")
    k = plate_case.n_control
    np.testing.assert_allclose(fitted.x[:k], edited.x[:k], atol=2e-3)  # heights, m
    np.testing.assert_allclose(fitted.x[k:2 * k], edited.x[k:2 * k], rtol=0.05)  # speeds
    on = plate_case.path.at_anchors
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
    X, F = editor.front
    assert len(X) == len(editor.solutions.options) > 0
    assert np.all(np.diff(F[:, 0]) >= 0)
    assert "(chosen)" in editor.solutions.label
    editor.adopt(editor.solutions.value)
    np.testing.assert_array_equal(editor.state.x, X[editor.solutions.value])
    assert editor.evaluation.f1 == pytest.approx(F[editor.solutions.value, 0], rel=1e-9)
    editor.undo_button.click()
    assert editor.state.same(editor.case.initial_state())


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
    draw_scene(v, plate_case, ev, "predicted", create=True)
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
    fig, ax, ax2, *_ = editor._figure_cache()
    for a in (ax, ax2):
        assert a.yaxis.get_major_formatter().get_useOffset() is False
    from widgets.scene import VIEWS
    assert list(editor.view.options) == list(VIEWS)     # a dropdown: no cut button labels
