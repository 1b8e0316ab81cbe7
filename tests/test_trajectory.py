"""Trajectory CSV, validation and the equal-arc-length discretization of Eq. 4."""
from __future__ import annotations

import numpy as np
import pytest

from spcp._plumbing.errors import InputError
from spcp.physics.trajectory import (HEADER, Samples, Trajectory, axis_to_quat, discretize,
                                     quat_to_axis, slerp, stack_samples)

DOWN = (0.0, 0.0, 1.0)


def line(t, xs, on, axis=DOWN, z=0.0):
    """Trajectory along x with a fixed spray axis."""
    n = len(t)
    pos = np.c_[xs, np.zeros(n), np.full(n, z)]
    return Trajectory.from_axis(t, pos, np.tile(axis, (n, 1)), on)


def random_trajectory(rng, m=12):
    t = np.cumsum(rng.uniform(0.05, 1.0, m))
    pos = rng.uniform(-0.2, 0.2, (m, 3))
    pos[3] = pos[2]                       # a dwell
    pos[7] = pos[6]                       # another
    axis = rng.normal(size=(m, 3))
    axis[3] = axis[2]
    on = rng.random(m) < 0.7
    on[0] = True
    return Trajectory.from_axis(t, pos, axis, on)


def test_csv_round_trip_is_exact(tmp_path):
    traj = random_trajectory(np.random.default_rng(1))
    path = tmp_path / "trajectory.csv"
    traj.to_csv(path)
    assert path.read_text().splitlines()[0] == ",".join(HEADER)
    back = Trajectory.from_csv(path)
    for name in ("t_s", "position_m", "quat_wxyz", "on"):
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name))
    assert not list(tmp_path.glob(".*part*")), "temporary file left behind"


def test_from_axis_gives_the_axes_back():
    rng = np.random.default_rng(2)
    axes = np.vstack([rng.normal(size=(50, 3)), [[0, 0, 1], [0, 0, -1], [1, 0, 0],
                                                  [0, 0, -1 + 1e-14]]])
    q = axis_to_quat(axes)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat_to_axis(q), axes / np.linalg.norm(axes, axis=1)[:, None],
                               atol=1e-7)


def test_direction_of_known_quaternions():
    # Identity: tool +z; a half turn about x: -z; a quarter turn about y: +x.
    h = np.sqrt(0.5)
    q = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [h, 0, h, 0]])
    traj = Trajectory([0, 1, 2], np.zeros((3, 3)), q, [1, 1, 0])
    np.testing.assert_allclose(traj.direction(), [[0, 0, 1], [0, 0, -1], [1, 0, 0]], atol=1e-15)


def test_slerp_halfway_between_two_axes():
    q0 = axis_to_quat(np.array([[0.0, 0.0, 1.0]]))
    q1 = axis_to_quat(np.array([[1.0, 0.0, 0.0]]))
    mid = quat_to_axis(slerp(q0, q1, np.array([0.5])))
    np.testing.assert_allclose(mid, [[np.sqrt(0.5), 0, np.sqrt(0.5)]], atol=1e-12)
    # The short way round even when the second quaternion has the opposite sign.
    np.testing.assert_allclose(quat_to_axis(slerp(q0, -q1, np.array([0.5]))), mid, atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_residence_times_add_up_to_the_gun_on_time(seed):
    traj = random_trajectory(np.random.default_rng(seed))
    for step in (1e-3, 7.3e-3, 0.05):
        s = discretize(traj, step)
        assert s.dt_s.min() > 0
        np.testing.assert_allclose(s.dt_s.sum(), traj.on_time_s(), rtol=1e-12)


def test_equal_arc_length_steps_with_a_partial_last_one():
    # 10.5 mm at 5 mm/s: ten 1 mm steps of 0.2 s and one of 0.5 mm (0.1 s), at the midpoints.
    traj = line([0.0, 2.1], [0.0, 0.0105], [1, 0])
    s = discretize(traj, 1e-3)
    assert len(s) == 11
    np.testing.assert_allclose(s.dt_s, [0.2] * 10 + [0.1], rtol=1e-12)
    np.testing.assert_allclose(s.position_m[:, 0], np.r_[np.arange(10) + 0.5, 10.25] * 1e-3,
                               rtol=1e-12)
    np.testing.assert_allclose(s.dt_s, s.dt_s * 0 + np.r_[[1e-3] * 10, 0.5e-3] / 5e-3)


def test_speed_sets_the_residence_time():
    slow = discretize(line([0.0, 2.0], [0.0, 0.1], [1, 0]))
    fast = discretize(line([0.0, 1.0], [0.0, 0.1], [1, 0]))
    np.testing.assert_allclose(slow.position_m, fast.position_m)
    np.testing.assert_allclose(slow.dt_s, 2 * fast.dt_s, rtol=1e-12)


def test_a_dwell_holds_its_whole_duration_at_the_pose():
    traj = line([0.0, 1.0, 4.0, 5.0], [0.0, 0.01, 0.01, 0.02], [1, 1, 1, 0])
    s = discretize(traj)
    at = np.flatnonzero(np.isclose(s.dt_s, 3.0))
    assert at.size == 1
    np.testing.assert_allclose(s.position_m[at[0]], [0.01, 0, 0])
    np.testing.assert_allclose(s.dt_s.sum(), 5.0, rtol=1e-12)


def test_turning_on_the_spot_is_resolved():
    axes = [[0, 0, 1], [1, 0, 0]]
    traj = Trajectory.from_axis([0.0, 2.0], np.zeros((2, 3)), axes, [1, 0])
    s = discretize(traj)
    assert len(s) > 100                    # a quarter turn in steps of at most 0.01 rad
    np.testing.assert_allclose(s.dt_s.sum(), 2.0, rtol=1e-12)
    np.testing.assert_allclose(s.position_m, 0.0)
    angle = np.arccos(np.clip(s.direction[:, 2], -1, 1))
    assert np.all(np.diff(angle) > 0) and angle[-1] < np.pi / 2


def test_gun_off_spans_give_no_samples():
    traj = line([0.0, 1.0, 2.0, 3.0], [0.0, 0.1, 0.2, 0.3], [1, 0, 1, 0])
    s = discretize(traj)
    x = s.position_m[:, 0]
    assert not np.any((x > 0.1) & (x < 0.2))
    np.testing.assert_allclose(s.dt_s.sum(), 2.0, rtol=1e-12)


def test_stack_pads_with_zero_residence_time():
    a = discretize(line([0.0, 1.0], [0.0, 0.01], [1, 0]))
    b = discretize(line([0.0, 1.0], [0.0, 0.025], [1, 0]))
    st = stack_samples([a, b])
    assert st.batched and st.position_m.shape == (2, 25, 3) and st.dt_s.shape == (2, 25)
    np.testing.assert_array_equal(st.dt_s[0, :10], a.dt_s)
    assert np.all(st.dt_s[0, 10:] == 0)
    np.testing.assert_array_equal(st.position_m[1], b.position_m)
    with pytest.raises(ValueError):
        stack_samples([])


def test_samples_reject_disagreeing_shapes():
    with pytest.raises(ValueError):
        Samples(np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(4))


def test_bad_step_is_an_input_error():
    traj = line([0.0, 1.0], [0.0, 0.01], [1, 0])
    for step in (0.0, -1e-3, float("nan")):
        with pytest.raises(InputError):
            discretize(traj, step)


GOOD = ["0,0,0,0.3,1,0,0,0,1", "1,0.1,0,0.3,1,0,0,0,0"]
BAD_CSV = {
    "wrong header": (["t,x,y,z,qx,qy,qz,qw,on"] + GOOD, "header"),
    "nan": ([",".join(HEADER), "0,0,0,nan,1,0,0,0,1", GOOD[1]], "line 2: position is not finite"),
    "not a number": ([",".join(HEADER), "0,0,0,abc,1,0,0,0,1", GOOD[1]],
                     "line 2: z is not a number"),
    "too few fields": ([",".join(HEADER), "0,0,0,1,0,0,0,1", GOOD[1]], "line 2: 8 fields"),
    "one row": ([",".join(HEADER), GOOD[0]], "at least 2 rows"),
    "no rows": ([",".join(HEADER)], "at least 2 rows"),
    "empty": ([], "empty file"),
    "time goes back": ([",".join(HEADER), GOOD[0], GOOD[1], "0.5,0.2,0,0.3,1,0,0,0,0"],
                       "line 4: time 0.5 s does not increase"),
    "repeated time": ([",".join(HEADER), GOOD[0], "0,0.1,0,0.3,1,0,0,0,0"],
                      "line 3: time 0 s does not increase"),
    "non-unit quaternion": ([",".join(HEADER), GOOD[0], "1,0.1,0,0.3,1.01,0,0,0,0"],
                            "line 3: quaternion is not unit length"),
    "on is 2": ([",".join(HEADER), "0,0,0,0.3,1,0,0,0,2", GOOD[1]], "line 2: on must be 0 or 1"),
    "on is 0.5": ([",".join(HEADER), "0,0,0,0.3,1,0,0,0,0.5", GOOD[1]],
                  "line 2: on must be 0 or 1"),
    "never on": ([",".join(HEADER), "0,0,0,0.3,1,0,0,0,0", "1,0.1,0,0.3,1,0,0,0,1"],
                 "never on"),
}


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_bad_csv_raises_input_error_naming_the_file(tmp_path, case):
    lines, problem = BAD_CSV[case]
    path = tmp_path / "trajectory.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        Trajectory.from_csv(path)
    assert e.value.path == str(path)
    assert problem in e.value.problem, e.value.problem


def test_missing_file_and_folder_are_input_errors(tmp_path):
    for path, problem in ((tmp_path / "nope.csv", "not found"), (tmp_path, "directory")):
        with pytest.raises(InputError) as e:
            Trajectory.from_csv(path)
        assert e.value.path == str(path) and problem in e.value.problem


def test_quaternions_within_tolerance_are_normalized(tmp_path):
    path = tmp_path / "trajectory.csv"
    path.write_text("\n".join([",".join(HEADER), "0,0,0,0.3,1.0005,0,0,0,1", GOOD[1]]) + "\n")
    traj = Trajectory.from_csv(path)
    np.testing.assert_allclose(np.linalg.norm(traj.quat_wxyz, axis=1), 1.0, atol=1e-15)


def test_arrays_are_validated_too():
    q = np.tile([1.0, 0, 0, 0], (2, 1))
    cases = [
        (([0.0, 0.0], np.zeros((2, 3)), q, [1, 0]), "row 1: time"),
        (([0.0, 1.0], np.zeros((2, 3)), q * 2, [1, 0]), "row 0: quaternion"),
        (([0.0, 1.0], np.zeros((2, 3)), q, [0, 1]), "never on"),
        (([0.0, 1.0], [[0, 0, np.nan], [0, 0, 0]], q, [1, 0]), "row 0: position"),
        (([0.0], np.zeros((1, 3)), q[:1], [1]), "at least 2 rows"),
        (([0.0, 1.0], np.zeros((2, 2)), q, [1, 0]), "shapes"),
        (([0.0, 1.0], np.zeros((2, 3)), q, [1, 3]), "row 1: on"),
    ]
    for args, problem in cases:
        with pytest.raises(InputError) as e:
            Trajectory(*args)
        assert e.value.path == "trajectory" and problem in e.value.problem, e.value.problem
    with pytest.raises(InputError, match="direction"):
        Trajectory.from_axis([0.0, 1.0], np.zeros((2, 3)), [[0, 0, 0], [0, 0, 1]], [1, 0])
