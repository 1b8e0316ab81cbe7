"""Eq. 26 and its NSGA-II solution: tables vs. direct evaluation, fronts, seeds, Dask, CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest
from factories import OPT_K as K
from factories import dome_case as world
from factories import km_model
from factories import opt_gun as _gun

from spcp._plumbing.errors import InputError
from spcp.cli import main
from spcp.experiments.lure_cases import painted_mask
from spcp.ingest.coverage import region_iou
from spcp.planning.objective import Bounds
from spcp.planning.optimize import choose, dask_client, non_dominated, optimize


def _population(obj, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return obj.xl + rng.random((n, obj.n_var)) * (obj.xu - obj.xl)


def test_deposition_table_matches_thickness_um():
    from spcp.physics.deposition import thickness_um

    case, _, _ = world()
    obj = case.objective
    path = obj.passes[0].path
    X = _population(obj, 4, seed=1)
    fast = obj.tables[0].thickness_um(path.samples(X))
    ref = thickness_um(_gun(), obj.points_m, obj.normals, path.to_samples(X))
    err = np.abs(fast - ref).max() / ref.max()
    rms = np.sqrt(np.mean((fast - ref) ** 2)) / np.sqrt(np.mean(ref ** 2))
    print(f"height table ({len(obj.tables[0].heights_m)} levels in 1/H): max error "
          f"{err:.2%} of the peak, RMS {rms:.2%}")
    assert err < 0.03 and rms < 0.01
    # at the tabulated heights themselves the table is exact
    h = obj.tables[0].heights_m[3]
    X[:, :K] = h
    fast = obj.tables[0].thickness_um(path.samples(X))
    ref = thickness_um(_gun(), obj.points_m, obj.normals, path.to_samples(X))
    np.testing.assert_allclose(fast, ref, rtol=1e-4, atol=1e-4 * ref.max())


@pytest.mark.parametrize("paints", [("green",), ("green", "blue")])
def test_vectorized_and_per_individual_evaluation_agree(paints):
    case, _, _ = world(paints)
    obj = case.objective
    X = _population(obj, 3, seed=2)
    X = np.vstack([X, case.x_initial])
    F = obj.evaluate(X)
    R = np.array([obj.evaluate_reference(x) for x in X])
    print(f"{'+'.join(paints)}: |f1 fast - f1 direct| max {np.abs(F[:, 0] - R[:, 0]).max():.1e}")
    np.testing.assert_allclose(F[:, 1], R[:, 1], rtol=1e-6)  # f2: the same spray time
    np.testing.assert_allclose(F[:, 0], R[:, 0], rtol=1e-2)
    # any split into chunks gives identical numbers (what the Dask path relies on)
    np.testing.assert_array_equal(np.vstack([obj.evaluate(X[:2]), obj.evaluate(X[2:])]), F)


def test_candidates_sharing_a_pass_are_simulated_once_with_the_same_result():
    """A batch whose rows repeat a pass's control block (a local search's candidates) gives
    the numbers of the same rows evaluated with every block distinct."""
    case, _, _ = world(("green", "blue"))
    obj = case.objective
    X = _population(obj, 6, seed=4)
    half = obj.n_var // 2
    cand = np.vstack([X, X[:3]])
    cand[6:, half:] = X[5, half:]        # pass 2 of the last rows = row 5's
    cand[:2, :half] = X[4, :half]        # pass 1 of the first rows = row 4's
    F = obj.evaluate(cand)
    one_by_one = np.vstack([obj.evaluate(np.vstack([x[None], X[[0]] + 1e-3])[:2])[:1]
                            for x in cand])  # each row beside a distinct one
    np.testing.assert_allclose(F, one_by_one, rtol=1e-12, atol=1e-12)


def test_bounds_front_and_seeds():
    case, _, _ = world()
    obj = case.objective
    a = optimize(obj, case.x_initial, pop_size=16, n_gen=6, seed=3, show_progress=False)
    assert np.all(a.X >= obj.xl - 1e-12) and np.all(a.X <= obj.xu + 1e-12)
    assert non_dominated(a.F).all() and len(a.F) >= 2
    from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting
    assert len(NonDominatedSorting().do(a.F, only_non_dominated_front=True)) == len(a.F)
    np.testing.assert_allclose(obj.evaluate(a.X), a.F)  # F belongs to X
    assert a.n_evaluations == 16 * 6 and a.evaluations_per_s > 0
    assert [r["gen"] for r in a.history] == list(range(1, 7))
    b = optimize(obj, case.x_initial, pop_size=16, n_gen=6, seed=3, show_progress=False)
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_array_equal(a.F, b.F)
    c = optimize(obj, case.x_initial, pop_size=16, n_gen=6, seed=4, show_progress=False)
    assert a.F.shape != c.F.shape or not np.array_equal(a.F, c.F)


def test_dask_local_cluster_gives_the_local_front():
    case, _, _ = world()
    obj = case.objective
    local = optimize(obj, case.x_initial, pop_size=12, n_gen=3, seed=7, show_progress=False)
    old_chunk = obj.chunk
    obj.chunk = 4  # several chunks per generation, spread over the workers
    try:
        local4 = optimize(obj, case.x_initial, pop_size=12, n_gen=3, seed=7,
                          show_progress=False)
        with dask_client(workers=2, processes=False) as client:
            remote = optimize(obj, case.x_initial, pop_size=12, n_gen=3, seed=7,
                              client=client, show_progress=False)
    finally:
        obj.chunk = old_chunk
    np.testing.assert_array_equal(local4.X, remote.X)
    np.testing.assert_array_equal(local4.F, remote.F)
    np.testing.assert_allclose(local.F, local4.F)


def test_optimization_recovers_the_painted_region():
    case, x_true, _ = world()
    obj = case.objective
    res = optimize(obj, case.x_initial, pop_size=40, n_gen=40, seed=0, show_progress=False)
    f1_true = obj.evaluate(x_true[None])[0, 0]
    best = int(np.argmin(res.F[:, 0]))
    target = painted_mask(obj.target_rgb, obj.base_rgb)
    iou0 = region_iou(target, painted_mask(obj.simulate(case.x_initial[None])[1][0],
                                           obj.base_rgb))
    iou = region_iou(target, painted_mask(obj.simulate(res.X[best][None])[1][0], obj.base_rgb))
    print(f"f1 initial {res.F_initial[0]:.3f} -> best {res.F[best, 0]:.3f} (sample's own "
          f"trajectory {f1_true:.3f}); IoU of the painted region {iou0:.2f} -> {iou:.2f}")
    assert 0.3 < target.mean() < 0.7  # the sample paints part of the workpiece
    assert res.F[best, 0] < 0.4 * res.F_initial[0]
    assert iou > 0.85 and iou > iou0 + 0.25


def test_choose_knee_and_budget():
    from spcp.planning.optimize import knee

    f2 = np.linspace(0.0, 10.0, 11)
    F = np.column_stack([np.where(f2 < 3, 1.0 - 0.3 * f2, 0.1 - 0.005 * (f2 - 3)), f2])
    assert knee(F) == 3  # where the steep part meets the flat one
    assert choose(F, f1_tolerance=0.0) == 10  # color first: the lowest f1
    assert choose(F, f1_tolerance=0.012) == 8  # or the least time within the tolerance
    assert choose(F, time_budget_s=5.0) == 5
    assert choose(F, time_budget_s=-1.0) == 0


def test_bad_bounds_raise():
    with pytest.raises(InputError, match="height"):
        Bounds(height_m=(0.2, 0.1))
    with pytest.raises(InputError, match="speed"):
        Bounds(speed_m_s=(0.0, 0.1))
    with pytest.raises(InputError):
        Bounds(height_m=(0.05, float("nan")))


# ---------------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def cli_files(tmp_path_factory):
    from spcp.ingest.clouds import Cloud, save_cloud

    case, x_true, _ = world()
    obj = case.objective
    d = tmp_path_factory.mktemp("optimize_cli")
    km_model().save(d / "model")
    save_cloud(d / "work.ply", Cloud(obj.points_m, obj.base_rgb))
    save_cloud(d / "target.ply", Cloud(obj.points_m, obj.target_rgb))
    (d / "empty.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
                                 "property float y\nproperty float z\nproperty uchar red\n"
                                 "property uchar green\nproperty uchar blue\nend_header\n")
    (d / "gun.json").write_text(json.dumps({"gun": {"model": "beta", "rate_um_s": 60.0,
                                                    "radius_m": 0.012, "height_m": 0.1}}))
    return d


def _cli(d, *extra, out="out"):
    return main(["optimize", str(d / "model"), "--workpiece", str(d / "work.ply"),
                 "--target", str(d / "target.ply"), "--paint", "green", "--gun",
                 str(d / "gun.json"), "--control-points", "6", "--pop", "8", "--gens", "3",
                 "--height-bounds", "0.06", "0.16", "--speed-bounds", "0.04", "0.3",
                 "--raster-spacing", "0.012", "--out", str(d / out), *extra])


def test_cli_writes_the_run(cli_files):
    import pandas as pd

    from spcp.physics.trajectory import Trajectory

    d = cli_files
    assert _cli(d) == 0
    out = d / "out"
    summary = json.loads((out / "summary.json").read_text())
    for key in ("initial", "chosen", "evaluations", "evaluations_per_s"):
        assert key in summary
    # NSGA-II's 8 x 3 plus the default search's refinement
    assert summary["evaluations"] > 24 and summary["search"]["strategy"] == "full"
    # searched from both default layouts; the lower predicted f1 won
    tried = summary["search"]["layouts"]
    assert set(tried) == {"raster", "fine"}
    assert summary["search"]["layout"] == min(tried, key=lambda k: tried[k]["predicted_f1"])
    assert summary["chosen"]["f1"] == pytest.approx(
        tried[summary["search"]["layout"]]["predicted_f1"], rel=1e-6)
    assert _cli(d, "--search", "nsga", out="out-nsga") == 0
    assert json.loads((d / "out-nsga" / "summary.json").read_text())["evaluations"] == 24
    front = pd.read_csv(out / "pareto.csv")
    assert list(front.columns[:3]) == ["f1", "f2", "height_m_1"] and front.shape[1] == 2 + 18
    assert non_dominated(front[["f1", "f2"]].to_numpy()).all()
    traj = Trajectory.from_csv(out / "best_trajectory.csv")
    # f2 is the whole path's time (Eq. 26 sums every dt_k, gun-off moves included); the
    # gun-on time is reported beside it
    assert abs(traj.duration_s() - summary["chosen"]["f2"]) < 1e-6 * max(1, traj.duration_s())
    assert abs(traj.on_time_s() - summary["chosen"]["gun_on_s"]) < 1e-6 * max(1, traj.on_time_s())
    assert summary["chosen"]["gun_on_s"] <= summary["chosen"]["f2"] + 1e-9
    for name in ("fig16_pareto.png", "fig17_before_after.png"):
        assert (out / name).stat().st_size > 10_000


def test_cli_with_a_spec_and_a_mesh_workpiece(cli_files, capsys):
    import pandas as pd

    from spcp.booth import cad
    from spcp.ingest.clouds import Cloud, save_cloud
    from spcp.ingest.mesh import sample_mesh, save_stl

    d = cli_files
    assert _cli(d, "--spec", "0", "40", "--spec-margin", "0.05", out="out-spec") == 0  # both ends
    out = d / "out-spec"
    summary = json.loads((out / "summary.json").read_text())
    sp = summary["spec"]
    assert sp["specs"][0]["min_um"] == 0 and sp["specs"][0]["margin"] == 0.05
    assert sp["chosen_feasible"] == (sp["chosen_cv"] == 0)
    assert 0 <= sp["feasible_on_front"] <= summary["front_size"]
    front = pd.read_csv(out / "pareto.csv")
    assert list(front.columns[:3]) == ["f1", "f2", "cv"]
    assert (front["cv"] == 0).sum() == sp["feasible_on_front"]
    assert (out / "thickness_spec.png").stat().st_size > 10_000
    assert "spec" in capsys.readouterr().out
    # a mesh workpiece in millimetres: sampled where the gun sees it, the target near it
    box = cad.box()
    save_stl(d / "box.stl", box, units="mm")
    s = sample_mesh(box, spacing_m=0.004)
    save_cloud(d / "box_target.ply", Cloud(s.points_m, np.clip(s.colors * [1, 0.4, 0.4], 0, 1)))
    assert main(["optimize", str(d / "model"), "--workpiece", str(d / "box.stl"), "--units",
                 "mm", "--mesh-spacing", "0.004", "--base-color", "0.9", "0.9", "0.9",
                 "--target", str(d / "box_target.ply"), "--paint", "green", "--gun",
                 str(d / "gun.json"), "--control-points", "6", "--pop", "8", "--gens", "2",
                 "--search", "nsga", "--layouts", "raster", "--out", str(d / "out-mesh")]) == 0
    m = json.loads((d / "out-mesh" / "summary.json").read_text())
    assert m["n_points"] == len(s) and m["chosen"]["gun_on_s"] <= m["chosen"]["f2"]
    capsys.readouterr()
    assert _cli(d, "--mesh-spacing", "0.004", out="bad-mesh") == 2
    assert "mesh" in capsys.readouterr().err
    assert _cli(d, "--spec", "40", "15", out="bad-spec") == 2
    assert "--spec" in capsys.readouterr().err


@pytest.mark.parametrize("change, message", [
    (["--height-bounds", "0.2", "0.1"], "height-bounds"),
    (["--speed-bounds", "-1", "0.3"], "speed-bounds"),
    (["--paint", "chartreuse"], "unknown paint"),
    (["--target", "{d}/empty.ply"], ""),
    (["--pop", "2"], "--pop"),
    (["--layouts", "diagonal"], "unknown layout"),
    (["--layouts", "fine", "--trajectory", "{d}/work.ply"], "--trajectory"),
    (["--polish", "-1"], "--polish"),
    (["--polish", "3", "--search", "nsga"], "no refinement"),
])
def test_cli_bad_inputs_exit_2(cli_files, capsys, change, message):
    d = cli_files
    change = [c.format(d=d) for c in change]
    assert _cli(d, *change, out="bad") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("spcp optimize: ") and message in err[0]
    assert "Traceback" not in err[0]
    assert not (d / "bad" / "summary.json").exists()


def test_outputs_never_go_into_a_capture(cli_files, capsys):
    d = cli_files
    (d / "cap").mkdir()
    (d / "cap" / "capture.json").write_text("{}")
    assert _cli(d, out="cap") == 2
    assert "capture folder" in capsys.readouterr().err
    assert sorted(p.name for p in (d / "cap").iterdir()) == ["capture.json"]


def test_with_paint_is_the_same_problem_in_another_paint():
    green, _, _ = world(("green",), n=600)
    blue_case, _, _ = world(("blue",), n=600)
    obj = green.objective.with_paint("blue")
    assert obj.passes[0].paint == "blue" and obj.tables[0] is green.objective.tables[0]
    X = _population(obj, 3, seed=2)
    fresh = blue_case.objective
    # the fresh problem's target is painted blue; compare the colors, not f1
    assert np.allclose(obj.simulate(X)[1], fresh.simulate(X)[1], atol=2e-3)
    two, _, _ = world(("green", "blue"), n=600)
    with pytest.raises(InputError):
        two.objective.with_paint("blue")


def test_choose_color_first():
    from spcp.planning.optimize import F1_TOLERANCE

    # a front from a near-zero spray to the lowest f1
    F = np.array([[0.60, 0.05], [0.30, 1.0], [0.102, 3.0], [0.1005, 4.0], [0.100, 6.0]])
    assert choose(F) == 2  # the least time within the tolerance of the lowest f1
    assert choose(F, f1_tolerance=0.0) == 4
    assert F[choose(F), 0] <= F[:, 0].min() + F1_TOLERANCE
    # a cheaper solution within the tolerance that leaves the target's region unpainted is
    # never chosen over one that paints it with lower f1
    cov = np.array([0.0, 0.4, 0.0, 0.9, 0.95])
    assert choose(F, coverage=cov) == 3
    cov = np.array([0.0, 0.4, 0.0, 0.0, 0.95])
    assert choose(F, coverage=cov) == 4
    # the budget rule stays
    assert choose(F, time_budget_s=3.5) == 2 and choose(F, time_budget_s=0.01) == 0
    # ties in f1 go to the shorter spray
    assert choose(np.array([[0.2, 3.0], [0.2, 1.0]])) == 1
