"""The search that reaches the target (issue 14): seeding from the target, knots at its
edges, the local refinement, and every needed pass used."""
from __future__ import annotations

import numpy as np
import pytest
from factories import dome_case as world

from spcp.planning.optimize import F1_TOLERANCE
from spcp.planning.search import (desired_films, place_knots, refine, retarget, seed_population,
                                  solve)


def fresh(paints=("green",), n=900):
    """A private copy of the small case (the search re-places a case's knots in place)."""
    import copy

    return copy.deepcopy(world(tuple(paints), n))


def test_desired_films_follow_the_target():
    case, _, t_true = fresh()
    films = desired_films(case.objective)
    assert films.shape == (1, len(t_true))
    painted, bare = t_true > 1.0, t_true <= 0
    assert (films[0][painted] > 0).mean() > 0.9
    assert (films[0][bare] == 0).mean() > 0.9


def test_knots_sit_at_the_edges():
    case, _, _ = fresh()
    path = case.objective.passes[0].path
    s = path.raster.s_m
    mid = 0.5 * (s[1:] + s[:-1])  # the samples' arc lengths
    i = path.n_samples // 3
    on = np.zeros(path.n_samples, dtype=bool)
    on[:i] = True
    edge = 0.5 * (mid[i - 1] + mid[i])
    knots = place_knots(path, on[None], path.n_control, guard_m=0.002)
    assert len(knots) == path.n_control and np.all(np.diff(knots) > 0)
    assert knots[0] == 0 and knots[-1] == pytest.approx(path.raster.length_m)
    assert np.isclose(knots, edge - 0.002, atol=1e-5).any()
    assert np.isclose(knots, edge + 0.002, atol=1e-5).any()


def test_seeds_are_in_bounds_and_paint_where_wanted():
    case, x_true, _ = fresh()
    obj = case.objective
    wishes = retarget(case)
    X = seed_population(case, wishes, 12, seed=0)
    assert X.shape == (12, obj.n_var)
    assert np.all(X >= obj.xl) and np.all(X <= obj.xu)
    F = obj.evaluate(X)
    F0 = obj.evaluate(case.x_initial[None])[0]
    # the plain seed (threshold 0.5, initial height, depth-matched speeds) beats the raster
    assert F[0, 0] < 0.6 * F0[0]


def test_refine_never_worsens_and_improves():
    case, _, _ = fresh()
    obj = case.objective
    x0 = case.x_initial
    f0 = obj.evaluate(x0[None])[0, 0]
    x, info = refine(obj, x0, max_iter=15)
    f = obj.evaluate(x[None])[0, 0]
    assert np.all(x >= obj.xl) and np.all(x <= obj.xu)
    assert info.f_end <= info.f_start and f < 0.7 * f0
    assert info.evaluations > 15


@pytest.mark.parametrize("paints", [("green",), ("green", "blue")])
def test_solve_full_beats_nsga_alone_and_uses_every_pass(paints):
    case_n, _, _ = fresh(paints)
    res_n, info_n = solve(case_n, pop_size=16, n_gen=6, seed=1, strategy="nsga")
    case_f, _, _ = fresh(paints)
    res_f, info_f = solve(case_f, pop_size=16, n_gen=6, seed=1, strategy="full",
                          refine_iter=10)
    print(f"{paints}: nsga f1 {res_n.F_chosen[0]:.4f} ({info_n.total_s:.1f} s), full "
          f"{res_f.F_chosen[0]:.4f} ({info_f.total_s:.1f} s)")
    assert res_f.F_chosen[0] < res_n.F_chosen[0]
    # the refined solution joined the front and the color-first rule picked from it
    assert res_f.F_chosen[0] <= res_f.F[:, 0].min() + F1_TOLERANCE
    used = [t is not None for t in case_f.trajectories(res_f.x_chosen)]
    assert all(used), used


def _plate(n_side=40, half_m=0.08):
    u = np.linspace(-half_m, half_m, n_side)
    uu, vv = np.meshgrid(u, u)
    pts = np.column_stack([uu.ravel(), vv.ravel(), np.full(uu.size, 0.4)])
    nrm = np.tile([0.0, 0.0, -1.0], (len(pts), 1))
    return pts, nrm


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 90.0, 125.0])
def test_target_sweep_runs_along_a_stripe(angle_deg):
    from spcp.planning.case import changed_region, target_sweep

    pts, nrm = _plate()
    a = np.radians(angle_deg)
    along = np.array([np.cos(a), np.sin(a), 0.0])
    across = np.array([-np.sin(a), np.cos(a), 0.0])
    base = np.full((len(pts), 3), 0.9)
    target = base.copy()
    stripe = np.abs(pts[:, :2] @ across[:2] - 0.02) < 0.015
    target[stripe] = (0.8, 0.1, 0.1)
    lone = int(np.argmax(np.abs(pts[:, :2] @ across[:2] - 0.02)))  # far from the stripe
    target[lone] = (0.1, 0.1, 0.8)  # one point of sensor noise: voted out
    changed = changed_region(pts, base, target)
    assert not changed[lone] and (changed != stripe).mean() < 0.03
    sweep = target_sweep(pts, nrm, base, target, spacing_m=0.03, step_m=0.003, lever_m=0.06)
    off = np.degrees(np.arccos(min(1.0, abs(float(sweep @ along)))))
    assert off <= 5.0 + 1e-6, off
    # nothing changed: no edges anywhere, and the tie keeps the cloud's longest axis (x on
    # a plate half as tall as it is wide)
    flat = pts[np.abs(pts[:, 1]) <= 0.04]
    bare = np.full((len(flat), 3), 0.9)
    tie = target_sweep(flat, nrm[:len(flat)], bare, bare, spacing_m=0.03, step_m=0.003,
                       lever_m=0.06)
    assert float(tie[0]) == pytest.approx(1.0)  # and the raster's sign: the same raster


def test_solve_layouts_keeps_the_lowest_predicted_f1_and_polish_never_worsens():

    from factories import OPT_BOUNDS, OPT_K, dome, km_model, opt_gun

    from spcp._plumbing.errors import InputError
    from spcp.ingest.clouds import Cloud
    from spcp.planning.case import Part, PathOptions, make_case
    from spcp.planning.search import solve_layouts

    case, _, _ = fresh(n=600)
    obj = case.objective
    pts, nrm = dome(600)

    def make(sweep, spacing_m):
        return make_case(km_model(), Part(pts, nrm, obj.base_rgb), Cloud(pts, obj.target_rgb),
                         ["green"], opt_gun(), bounds=OPT_BOUNDS,
                         path=PathOptions(n_control=OPT_K, spacing_m=spacing_m, sweep=sweep),
                         show_progress=False)

    kw = dict(pop_size=12, n_gen=3, seed=0, refine_iter=4)
    won, res, info, _ = solve_layouts(make, opt_gun().radius_m, layouts=["raster", "fine"],
                                      **kw)
    f = {k: v.predicted_f1 for k, v in info.layouts.items()}
    assert set(f) == {"raster", "fine"} and info.layout == min(f, key=f.get)
    assert res.F_chosen[0] == pytest.approx(min(f.values()))
    # the fine layout's path has more rows than the raster's
    n_samples = {n: v.samples for n, v in info.layouts.items()}
    assert n_samples["fine"] > n_samples["raster"]
    _, res_p, info_p, _ = solve_layouts(make, opt_gun().radius_m, layouts=["raster", "fine"],
                                        polish_iter=6, **kw)
    # the polished solution joins the front: its lowest f1 never rises, and the color-first
    # rule still picks within its tolerance of it
    assert info_p.layout == info.layout
    assert res_p.F[:, 0].min() <= res.F[:, 0].min() + 1e-12
    assert res_p.F_chosen[0] <= res_p.F[:, 0].min() + F1_TOLERANCE
    assert info_p.polish is not None and info_p.polish.f_end <= info_p.polish.f_start
    # with a time budget that only the slower layout's choice breaks, the other one wins:
    # a pair of layouts whose f1 winner is the slower one (f2 is the whole path's time,
    # so which pair that is depends on the rows' lengths)
    for pair in (["raster", "fine"], ["raster", "along-target"], ["fine", "along-target"]):
        _, _, info, _ = solve_layouts(make, opt_gun().radius_m, layouts=pair, **kw)
        slow = max(info.layouts, key=lambda k: info.layouts[k].f2_s)
        fast = min(info.layouts, key=lambda k: info.layouts[k].f2_s)
        if slow == info.layout and info.layouts[slow].f2_s > info.layouts[fast].f2_s:
            break
    else:
        pytest.fail("no pair of layouts whose f1 winner is the slower one")
    budget = 0.5 * (info.layouts[slow].f2_s + info.layouts[fast].f2_s)
    _, res_b, info_b, _ = solve_layouts(make, opt_gun().radius_m, layouts=pair,
                                        time_budget_s=budget, **kw)
    fits = {k for k, v in info_b.layouts.items() if v.f2_s <= budget}
    assert fits and info_b.layout in fits and res_b.F_chosen[1] <= budget
    with pytest.raises(InputError, match="unknown layout"):
        solve_layouts(make, opt_gun().radius_m, layouts=["diagonal"], **kw)
