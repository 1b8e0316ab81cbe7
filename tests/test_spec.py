"""Film-thickness specs (spcp.planning.spec) and f2 (the whole path's time): classes, the
constraints against an elementwise reference, pymoo's constraint violation and feasibility on
the front, the color-first choice among feasible solutions, the spec changing the plan."""
from __future__ import annotations

import numpy as np
import pytest
from factories import OPT_BOUNDS, OPT_K, dome_case, km_model, opt_gun

from spcp._plumbing.errors import InputError
from spcp.ingest.clouds import Cloud
from spcp.planning.case import Part, PathOptions, make_case
from spcp.planning.optimize import choose, constraint_violation, optimize
from spcp.planning.search import solve
from spcp.planning.spec import (IN_SPEC, OUTSIDE, TOO_THICK, TOO_THIN, FilmSpec, changed_region,
                                classify, constraint_values, region_mask, spec_report)


def test_classify_and_report_on_known_films():
    t = np.array([0.0, 5.0, 15.0, 30.0, 40.0, 41.0, 100.0, 20.0])
    spec = FilmSpec(15, 40)
    mask = np.array([True] * 7 + [False])
    cls = classify(t, spec, mask)
    assert cls.tolist() == [TOO_THIN, TOO_THIN, IN_SPEC, IN_SPEC, IN_SPEC, TOO_THICK, TOO_THICK,
                            OUTSIDE]
    rep = spec_report(t, [spec], [mask])[0]
    assert rep.n == 7
    assert (rep.in_spec, rep.too_thin, rep.too_thick) == pytest.approx((3 / 7, 2 / 7, 2 / 7))
    # two overlapping regions: the worst verdict wins (too thin over too thick)
    strict = FilmSpec(35, 38, name="strict")
    both = classify(t, [spec, strict], [mask, np.array([False, False, False, True, True, True,
                                                        False, False])])
    assert both[3] == TOO_THIN and both[4] == TOO_THICK and both[5] == TOO_THICK
    assert classify(t, spec).tolist()[-1] == IN_SPEC  # no mask: every point in the region


def test_constraints_are_zero_exactly_in_the_band_and_match_a_reference():
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 60, (200, 7))  # (N, P)
    t[:, 0] = rng.uniform(16.5, 36, 200)  # individual 0 in the band (with the margin)
    spec = FilmSpec(15, 40, margin=0.1)
    mask = rng.random(200) < 0.6
    G = constraint_values(t, [spec], [mask])
    lo, hi = 15 * 1.1, 40 * 0.9
    assert spec.plan_band_um == pytest.approx((lo, hi))
    for p in range(7):  # elementwise reference
        tr = t[mask, p]
        thin = np.mean([max(0.0, lo - x) / lo for x in tr])
        thick = np.mean([max(0.0, x - hi) / hi for x in tr])
        assert G[p] == pytest.approx([thin, thick], rel=1e-12)
    assert np.all(G[0] == 0) and np.all(G[1:].sum(axis=1) > 0)
    # a zero minimum has no thin constraint
    assert np.all(constraint_values(t, [FilmSpec(0, 50)], [mask])[:, 0] == 0)


def test_spec_validation_and_regions():
    for bad in ((40, 15), (-1, 10), (np.nan, 10), (0, 2e4)):
        with pytest.raises(InputError):
            FilmSpec(*bad)
    with pytest.raises(InputError, match="margin"):
        FilmSpec(15, 16, margin=0.3)
    with pytest.raises(InputError, match="region"):
        FilmSpec(15, 40, region="everywhere")
    case, _, _ = dome_case()
    obj = case.objective
    target = region_mask(FilmSpec(1, 2), obj.points_m, obj.base_rgb, obj.target_rgb)
    assert np.array_equal(target, changed_region(obj.points_m, obj.base_rgb, obj.target_rgb))
    assert region_mask(FilmSpec(1, 2, "part"), obj.points_m, obj.base_rgb, None).all()
    # a region cloud: the part's points near it
    cloud = obj.points_m[obj.points_m[:, 0] < 0]
    near = region_mask(FilmSpec(1, 2, cloud), obj.points_m, obj.base_rgb, None)
    assert np.array_equal(near, obj.points_m[:, 0] < 0) or \
        np.mean(near == (obj.points_m[:, 0] < 0)) > 0.98
    with pytest.raises(InputError, match="covers none"):
        region_mask(FilmSpec(1, 2, cloud + 1.0), obj.points_m, obj.base_rgb, None)


def _spec_case(spec: FilmSpec):
    case, _, _ = dome_case()
    obj = case.objective
    return make_case(km_model(), Part(obj.points_m, obj.normals, obj.base_rgb),
                     Cloud(obj.points_m, obj.target_rgb), ["green"], opt_gun(),
                     bounds=OPT_BOUNDS, path=PathOptions(n_control=OPT_K, spacing_m=0.012),
                     show_progress=False, specs=[spec])


def test_vectorized_constraints_and_f2_agree_with_the_direct_evaluation():
    case = _spec_case(FilmSpec(5, 45))
    obj = case.objective
    assert obj.n_constr == 2
    rng = np.random.default_rng(3)
    X = np.vstack([case.x_initial, obj.xl + rng.random((3, obj.n_var)) * (obj.xu - obj.xl)])
    F, G = obj.evaluate_fg(X)
    R = np.array([obj.evaluate_reference(x) for x in X])
    np.testing.assert_allclose(F[:, 1], R[:, 1], rtol=1e-6)
    np.testing.assert_allclose(G, R[:, 2:], rtol=0.05, atol=2e-3)
    # f2 is the whole path's time: at least the gun-on time, more where the gun is off
    on = obj.gun_on_time_s(X)
    assert np.all(F[:, 1] >= on - 1e-12) and np.any(F[:, 1] > on + 1e-3)
    for x, f2 in zip(X, F[:, 1]):
        (traj,) = case.trajectories(x)
        assert traj is None or traj.duration_s() == pytest.approx(f2, rel=1e-6)


def test_front_reports_violation_and_the_choice_is_feasible():
    case = _spec_case(FilmSpec(0, 40))  # the unconstrained choice paints up to ~58 um
    obj = case.objective
    res = optimize(obj, case.x_initial, pop_size=24, n_gen=8, seed=0, show_progress=False)
    assert res.G.shape == (len(res.F), 2)
    np.testing.assert_allclose(res.CV, np.maximum(res.G, 0).sum(axis=1))
    F, G = obj.evaluate_fg(res.X)  # G belongs to X
    np.testing.assert_allclose(G, res.G)
    assert res.feasible.any() and res.feasible.all()  # the front is the feasible set
    assert res.cv_chosen == 0.0
    # pymoo's own constraint violation of the same population agrees with ours
    from pymoo.core.individual import calc_cv
    np.testing.assert_allclose(calc_cv(G=G), constraint_violation(G), rtol=1e-12)


def test_choose_is_color_first_among_feasible_solutions():
    F = np.array([[0.10, 9.0], [0.102, 3.0], [0.20, 1.0], [0.30, 0.5]])
    cv = np.array([0.5, 0.0, 0.0, 0.0])
    assert choose(F) == 1  # unconstrained: the least time within the tolerance
    assert choose(F, cv=cv) == 1
    cv = np.array([0.0, 0.2, 0.0, 0.0])
    assert choose(F, cv=cv) == 0  # the infeasible cheaper one is out
    cv = np.array([0.3, 0.2, 0.0, 0.1])
    assert choose(F, cv=cv) == 2
    cv = np.array([0.3, 0.2, 0.4, 0.1])
    assert choose(F, cv=cv) == 3  # none feasible: the least violation
    assert choose(F, cv=np.array([0.0, 0.0, 0.0, 0.0]), time_budget_s=2.0) == 2


def test_a_spec_changes_the_plan_and_the_plan_meets_it():
    free, _, _ = dome_case()
    res_free, _ = solve(free, pop_size=24, n_gen=10, seed=0, refine_iter=10)
    spec = FilmSpec(0, 40)
    t_free = free.objective.total_thickness_um(res_free.x_chosen[None])[0]
    mask = region_mask(spec, free.objective.points_m, free.objective.base_rgb,
                       free.objective.target_rgb)
    rep_free = spec_report(t_free, [spec], [mask])[0]
    assert rep_free.too_thick > 0  # without the spec the choice is too thick in places
    case = _spec_case(spec)
    res, info = solve(case, pop_size=24, n_gen=10, seed=0, refine_iter=10)
    t = case.objective.total_thickness_um(res.x_chosen[None])[0]
    rep = spec_report(t, [spec], case.objective.spec_masks)[0]
    print(f"unconstrained: f1 {res_free.F_chosen[0]:.4f}, {100 * rep_free.in_spec:.1f} % in "
          f"spec; with the spec: f1 {res.F_chosen[0]:.4f}, {100 * rep.in_spec:.1f} % in spec")
    assert res.cv_chosen == 0 and rep.in_spec == 1.0
    cls = case.objective.spec_classes(res.x_chosen)  # the editor's view of the same film
    np.testing.assert_array_equal(cls, classify(t, [spec], case.objective.spec_masks))
    assert set(np.unique(cls)) <= {IN_SPEC, OUTSIDE}
    assert res.F_chosen[0] >= res_free.F_chosen[0] - 0.01  # the spec costs color, if any


def test_film_scaled_changes_only_speeds_and_never_adds_violation():
    from spcp.planning.search import FILM_FACTORS, film_scaled

    case = _spec_case(FilmSpec(5, 12))  # the initial raster sprays more than this band
    obj = case.objective
    x0 = case.x_initial
    _, G0 = obj.evaluate_fg(x0[None])
    assert constraint_violation(G0)[0] > 0
    x = film_scaled(obj, x0)
    H0, v0, c0 = obj.passes[0].path.split(x0)
    H, v, c = obj.passes[0].path.split(x)
    np.testing.assert_array_equal(H, H0)  # heights and gun states as they were
    np.testing.assert_array_equal(c, c0)
    assert np.all(v >= obj.bounds.speed_m_s[0] - 1e-12) and np.all(v <= obj.bounds.speed_m_s[1])
    ratio = v0 / v  # one factor of FILM_FACTORS (where no bound clipped it)
    free = (v > obj.bounds.speed_m_s[0] + 1e-9) & (v < obj.bounds.speed_m_s[1] - 1e-9)
    assert free.any() and np.ptp(ratio[free]) < 1e-9
    assert np.min(np.abs(FILM_FACTORS - ratio[free][0])) < 1e-9
    assert ratio[free][0] < 1  # a thinner film: faster
    _, G = obj.evaluate_fg(x[None])
    assert constraint_violation(G)[0] < constraint_violation(G0)[0]


@pytest.mark.parametrize("case", ["coat", "held-coat"])
def test_coat_area_lies_between_the_target_rows_on_the_plate(case) -> None:
    """A spec case's coat area (spec_loop.COAT_AREAS) is on the plate, between the outer rows'
    centre lines of its target (closed_loop.target_passes) and inside their ends."""
    from spcp.booth import protocols
    from spcp.experiments.closed_loop import target_passes
    from spcp.experiments.spec_loop import coat_area

    work = protocols.workpiece("B")
    uv = lambda p: (np.asarray(p) - work.center_m) @ work.axes[:, :2]  # noqa: E731
    area = uv(coat_area(case))
    (paint, traj), = target_passes(case)
    rows = uv(traj.position_m)  # the serpentine's corners: every row's two ends
    half = 0.5 * protocols.PLATE_SIZE_M["B"]
    assert np.all(np.abs(area) <= half)
    assert np.isclose(area[:, 1].min(), rows[:, 1].min(), atol=1e-3)
    assert np.isclose(area[:, 1].max(), rows[:, 1].max(), atol=1e-3)
    assert rows[:, 0].min() < area[:, 0].min() and area[:, 0].max() < rows[:, 0].max()
