"""Editor latency: from a slider change to the scene update sent to a live meshcat server.

Goal: at most 100 ms for a 50k-point workpiece and a 200-sample trajectory (one raster segment
is one spray sample, Eq. 4), on this machine. The workpiece is the booth's lure as the camera
sees it (``spcp.planning.optimize.lure_sample``, case 1, 50k points), the path the slicing raster
of its flank resampled to 201 anchors, 24 control points. The color model is a linear model fitted
to synthetic colors: the editor never calls the model per edit
(``spcp.planning.prediction.Predictor`` tabulates it once), so its kind does not change the
latency.

Each of the ``--edits`` changes sets ``editor.height.value`` (the same observe callback as a
drag) on a random control point, inside an asyncio loop as in a kernel. "Scene sent" is the
time until the meshcat server acknowledged the last command of the redraw; "callback" the
whole callback (labels included; the history plot is deferred until edits pause). Side by side,
in the same run: the straightforward per-edit evaluation the tables replace
(``ColorObjective.evaluate_reference``: trajectory -> Eq. 4 samples -> culled thickness ->
model), timed for a few edits.

Run: ``.venv/bin/python benchmarks/bench_editor.py [--points 50000] [--samples 200]``.
"""
from __future__ import annotations

import argparse
import asyncio
import time

import numpy as np


def _linear_model():
    from spcp.ingest.palette import Palette
    from spcp.ingest.schema import Normalization
    from spcp.models.features import features
    from spcp.models.registry import make_model

    rng = np.random.default_rng(0)
    pal = Palette()
    n = 4000
    base = rng.uniform(0.2, 0.95, (n, 3))
    t = rng.uniform(0.0, 1.0, n)
    cls = rng.choice([1, 3, 4], n)
    paint = np.array([[0.9] * 3, [0.8, 0.1, 0.1], [0.9, 0.8, 0.1], [0.1, 0.2, 0.8],
                      [0.1, 0.6, 0.2]])
    a = (1.0 - np.exp(-3.0 * t))[:, None]
    y = base * (1.0 - a) + paint[cls] * a
    X = features(base, t, cls, pal.n_classes)
    m = make_model("lr", pal.n_classes, normalization=Normalization(0.0, 40.0), palette=pal)
    m.fit(X[:3200], y[:3200], X[3200:], y[3200:])
    return m


def build_case(n_points: int, n_samples: int):
    from spcp.experiments.lure_cases import LURE_BOUNDS, lure_sample
    from spcp.ingest.normals import estimate_normals
    from spcp.ingest.clouds import Cloud
    from spcp.planning.case import Part, PathOptions, make_case
    from spcp.planning.raster import slice_cloud
    from widgets.editor import EditorCase

    sample = lure_sample("case1", n_points=n_points, seed=0)
    pts = sample["points_m"]
    nrm = estimate_normals(pts, toward=(0.0, 0.0, 0.0))
    spacing = 0.010
    # the path step that gives n_samples segments, measured as make_case() measures it
    # (|d anchor| + H_min |d normal|; binning depends a little on the step)
    lever = LURE_BOUNDS.height_m[0]
    step = 1e-3
    for _ in range(6):
        got = len(slice_cloud(pts, nrm, spacing_m=spacing, step_m=step, lever_m=lever).s_m) - 1
        if got == n_samples:
            break
        step *= got / n_samples
    problem = make_case(_linear_model(), Part(pts, nrm, sample["base_rgb"]),
                        Cloud(pts, sample["target_rgb"]), ["green"], sample["gun"],
                        bounds=LURE_BOUNDS,
                        path=PathOptions(n_control=24, spacing_m=spacing, step_m=step),
                        show_progress=False)
    return EditorCase(problem.objective, problem.x_initial, name="lure (benchmark)")


class _Timed:
    """A window proxy that notes when each command was acknowledged."""

    def __init__(self, window):
        self.window = window
        self.web_url = window.web_url
        self.sent: list[tuple[float, str]] = []

    def send(self, command) -> None:
        self.window.send(command)
        self.sent.append((time.perf_counter(), command.lower()["type"]))

    def get_scene(self) -> str:
        return self.window.get_scene()

    def close(self) -> None:
        self.window.close()


async def _edits(editor, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    win = editor.viewer.window
    scene, total = [], []
    k = editor.case.n_control()
    lo, hi = editor.height.min, editor.height.max
    for _ in range(n):
        editor.point.value = int(rng.integers(1, k + 1))
        await asyncio.sleep(0)
        value = float(rng.uniform(lo, hi))
        win.sent.clear()
        t0 = time.perf_counter()
        editor.height.value = value
        t1 = time.perf_counter()
        last = [t for t, kind in win.sent if kind == "set_animation"][-1]
        scene.append(last - t0)
        total.append(t1 - t0)
        await asyncio.sleep(0.02)  # the kernel goes back to its loop between messages
    return np.array(scene), np.array(total)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=50_000)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--edits", type=int, default=60)
    ap.add_argument("--reference-edits", type=int, default=3)
    args = ap.parse_args()

    from spcp._plumbing.progress import set_enabled
    from widgets import viewer as V
    from widgets.editor import TrajectoryEditor
    from widgets.state import EditState

    set_enabled(False)
    t0 = time.perf_counter()
    case = build_case(args.points, args.samples)
    setup_s = time.perf_counter() - t0
    obj = case.objective
    print(f"workpiece {len(obj.points_m)} points, path {case.path().n_samples} samples, "
          f"{case.n_control()} control points; setup (booth, tables) {setup_s:.1f} s")

    live = V.get_viewer()
    try:
        timed = V.Viewer(_Timed(live.window))
        t0 = time.perf_counter()
        editor = TrajectoryEditor(case, viewer=timed)
        print(f"editor created (first full scene) in {time.perf_counter() - t0:.2f} s")
        rng = np.random.default_rng(0)
        scene, total = asyncio.run(_edits(editor, args.edits, rng))
        assert editor.last_error is None, editor.last_error

        t_eval = []
        for _ in range(args.edits):
            t0 = time.perf_counter()
            case.evaluate(EditState(editor.state.x, "green"))
            t_eval.append(time.perf_counter() - t0)
        t_ref = []
        for _ in range(args.reference_edits):
            t0 = time.perf_counter()
            obj.evaluate_reference(editor.state.x)
            t_ref.append(time.perf_counter() - t0)
        editor.close()
    finally:
        V.stop_viewer()

    def ms(a, q: float) -> float:
        return 1e3 * float(np.percentile(a, q))

    print(f"\n{args.edits} slider edits (height of a random control point):")
    print(f"  slider -> scene sent      median {ms(scene, 50):6.1f} ms   "
          f"p95 {ms(scene, 95):6.1f} ms   goal <= 100 ms: "
          f"{'met' if ms(scene, 95) <= 100 else 'NOT met'}")
    print(f"  whole callback            median {ms(total, 50):6.1f} ms   "
          f"p95 {ms(total, 95):6.1f} ms")
    print(f"  of which evaluation       median {ms(t_eval, 50):6.1f} ms")
    print(f"  reference evaluation      median {ms(t_ref, 50):6.1f} ms "
          f"({args.reference_edits} edits: discretize + culled thickness + model)")
    print(f"  ratio reference / tables  {np.median(t_ref) / np.median(t_eval):6.1f} x")


if __name__ == "__main__":
    main()
