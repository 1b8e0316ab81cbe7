"""Robot programs (spcp.export, spcp export): RAPID and KRL read back by an independent reader
(tests/robot_programs.py) reproduce the trajectory's poses (0.1 mm, 0.1 degree), speeds (1 %)
and gun events; their syntax is checked by the subset's grammar; CSV and JSON tables."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from robot_programs import (ProgramError, abc_matrix, angle_deg, quat_matrix, read_krl,
                            read_rapid)

from spcp.cli import main
from spcp.export import ExportOptions, Frame, program_text, write_program
from spcp.physics.trajectory import Trajectory

POS_TOL_MM = 0.1
ANGLE_TOL_DEG = 0.1
SPEED_TOL = 0.01


def raster_trajectory(seed: int = 0) -> Trajectory:
    """A serpentine over a tilted, curved strip: orientation varying along the rows, speeds
    varying from row to row, the gun off on the turns and on a span inside a row."""
    rng = np.random.default_rng(seed)
    pts, axes, on, t = [], [], [], [0.0]
    for row in range(4):
        u = np.linspace(-0.06, 0.06, 40)[:: 1 if row % 2 == 0 else -1]
        v = np.full_like(u, 0.02 * row - 0.03)
        z = 0.25 + 0.02 * np.cos(8 * u) + 0.01 * v
        p = np.column_stack([u, v, z])
        n = np.column_stack([0.16 * np.sin(8 * u), -0.01 * np.ones_like(u), -np.ones_like(u)])
        pts.append(p)
        axes.append(-n)  # spray along +z, tilting with the surface
        state = np.ones(len(u), dtype=bool)
        if row == 2:
            state[15:22] = False  # a gap inside a row
        state[-1] = False  # off on the turn to the next row
        on.append(state)
    p = np.vstack(pts)
    speed = np.repeat(rng.uniform(0.05, 0.4, 4), 40)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    t = np.concatenate([[0.0], np.cumsum(seg / speed[1:])])
    return Trajectory.from_axis(t, p, np.vstack(axes), np.concatenate(on))


SPRAY_TO_X = [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]  # columns: z, y, -x


def _matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def expected_events(traj: Trajectory) -> list[tuple[int, bool]]:
    """(row, new state) where the trajectory's gun switches: on[i] holds from row i, the
    gun is off before the first row and from the last."""
    out, state = [], False
    for i in range(len(traj)):
        s = bool(traj.on[i]) if i < len(traj) - 1 else False
        if s != state:
            out.append((i, s))
            state = s
    return out


def check_round_trip(traj: Trajectory, prog, *, axis: str, standoff_mm: float,
                     approach_mm_s: float) -> dict[str, float]:
    """The program read back against the trajectory; returns the largest deviations."""
    path = prog.moves[1:-1]  # the approach (joint move) and the retract around the rows
    assert len(path) == len(traj), (len(path), len(traj))
    p = traj.position_m * 1e3
    pos_err = max(math.dist(m.x_mm, tuple(q)) for m, q in zip(path, p))
    ang = []
    for m, q in zip(path, traj.quat_wxyz):
        r_traj = quat_matrix(q)
        want = _matmul(r_traj, SPRAY_TO_X) if axis == "x" else r_traj
        got = quat_matrix(m.quat_wxyz) if m.quat_wxyz is not None else abc_matrix(*m.abc_deg)
        ang.append(angle_deg(want, got))
    dt = np.diff(traj.t_s)
    v_want = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    v_got = np.array([m.speed_mm_s for m in path[1:]])
    speed_err = float(np.max(np.abs(v_got / v_want - 1.0)))
    # the move onto the first row comes from the approach pose, standoff back along the spray
    spray = traj.direction()
    assert math.dist(prog.moves[0].x_mm, tuple(p[0] - standoff_mm * spray[0])) < POS_TOL_MM
    assert math.dist(prog.moves[-1].x_mm, tuple(p[-1] - standoff_mm * spray[-1])) < POS_TOL_MM
    assert prog.moves[0].speed_mm_s is None and not prog.moves[0].gun
    assert abs(path[0].speed_mm_s / approach_mm_s - 1) < SPEED_TOL
    assert abs(prog.moves[-1].speed_mm_s / approach_mm_s - 1) < SPEED_TOL
    assert not prog.moves[-1].gun  # retract with the gun off
    # gun events at the right rows (move k of the program is row k - 1)
    got = [(k - 1, s) for k, s in prog.events]
    assert got == expected_events(traj)
    return {"pos_mm": pos_err, "angle_deg": max(ang), "speed": speed_err}


@pytest.mark.parametrize("fmt", ["rapid", "krl"])
def test_program_round_trips_through_an_independent_reader(fmt):
    traj = raster_trajectory()
    opts = ExportOptions(tool=Frame((0.0, 12.5, 180.0), (0.9659258, 0.0, 0.258819, 0.0)),
                         wobj=Frame((850.0, -120.0, 640.5)), standoff_m=0.08,
                         approach_speed_m_s=0.25)
    text = program_text(traj, fmt, opts, name="strip1")
    prog = read_rapid(text) if fmt == "rapid" else read_krl(text)
    axis = "z" if fmt == "rapid" else "x"
    err = check_round_trip(traj, prog, axis=axis, standoff_mm=80.0, approach_mm_s=250.0)
    print(fmt, err)
    assert err["pos_mm"] < POS_TOL_MM and err["angle_deg"] < ANGLE_TOL_DEG
    assert err["speed"] < SPEED_TOL
    assert prog.name == "strip1"
    # the frames the user gave, as the program states them
    if fmt == "rapid":
        assert prog.tool[1][0] == pytest.approx([0.0, 12.5, 180.0])
        assert prog.tool[1][1] == pytest.approx([0.9659258, 0.0, 0.258819, 0.0], abs=1e-6)
        assert prog.base[3][0] == pytest.approx([850.0, -120.0, 640.5])
    else:
        assert [prog.tool[k] for k in "XYZ"] == pytest.approx([0.0, 12.5, 180.0])
        r = abc_matrix(prog.tool["A"], prog.tool["B"], prog.tool["C"])
        assert angle_deg(r, quat_matrix((0.9659258, 0.0, 0.258819, 0.0))) < 1e-3
        assert [prog.base[k] for k in "XYZ"] == pytest.approx([850.0, -120.0, 640.5])
    # the header says what is not checked
    assert "NOT CHECKED" in text and "singularities" in text and "collisions" in text


def test_spray_axis_can_be_chosen_and_fine_points():
    traj = raster_trajectory(1)
    text = program_text(traj, "krl", ExportOptions(spray_axis="z", zone_mm=0.0))
    prog = read_krl(text)
    check_round_trip(traj, prog, axis="z", standoff_mm=100.0, approach_mm_s=200.0)
    assert all(m.fine for m in prog.moves) and "C_DIS" not in text
    text = program_text(traj, "rapid", ExportOptions(spray_axis="x"))
    check_round_trip(traj, read_rapid(text), axis="x", standoff_mm=100.0, approach_mm_s=200.0)


def test_dwells_stop_wait_and_switch_the_gun_there():
    # a fixed-point spray: move in, dwell 1.5 s with the gun on, move on with it off
    p = np.array([[0.0, 0.0, 0.2], [0.01, 0.0, 0.2], [0.01, 0.0, 0.2], [0.05, 0.0, 0.2]])
    traj = Trajectory.from_axis([0.0, 0.1, 1.6, 2.0], p, np.tile([0.0, 0.0, 1.0], (4, 1)),
                                [False, True, False, False])
    for fmt, reader in (("rapid", read_rapid), ("krl", read_krl)):
        prog = reader(program_text(traj, fmt))
        dwell = [m for m in prog.moves if m.wait_s > 0]
        assert len(dwell) == 1 and dwell[0].wait_s == pytest.approx(1.5)
        assert dwell[0].fine and dwell[0].gun and dwell[0].gun_after_wait is False
        assert [s for _, s in prog.events] == [True, False]


@pytest.mark.parametrize("fmt, bad", [
    ("rapid", lambda s: s.replace("ConfL \\Off;", "ConfL \\Off")),                # no ';'
    ("rapid", lambda s: s.replace(",[0,0,0,0],", ",[0,0,0],", 1)),                # confdata
    ("rapid", lambda s: s.replace("MoveL pstrip1_2,", "MoveL pstrip1_99999,", 1)),  # undeclared
    ("rapid", lambda s: s.replace("ENDPROC", "")),
    ("rapid", lambda s: s.replace("TriggIO gunOnstrip1, 0 ", "TriggIO gunOnstrip1, 5 ")),
    ("krl", lambda s: s.replace("LIN {", "LIN {X 1, ", 1)),                       # bad frame
    ("krl", lambda s: s.replace("TRIGGER WHEN DISTANCE=1", "TRIGGER WHEN DISTANCE=0", 1)),
    ("krl", lambda s: s.replace("TRIGGER WHEN DISTANCE=1 DELAY=0 DO ", "", 1)),   # plain $OUT
    ("krl", lambda s: s.replace("$VEL.CP", "$VEL.CPX", 1)),
    ("krl", lambda s: s.rstrip().removesuffix("END")),
])
def test_the_grammar_catches_what_is_outside_the_subset(fmt, bad):
    text = program_text(raster_trajectory(), fmt, name="strip1")
    (read_rapid if fmt == "rapid" else read_krl)(text)  # the real one parses
    with pytest.raises(ProgramError):
        (read_rapid if fmt == "rapid" else read_krl)(bad(text))


def test_csv_and_json_tables():
    import pandas as pd

    traj = raster_trajectory()
    table = pd.read_csv(__import__("io").StringIO(program_text(traj, "csv")), comment="#")
    doc = json.loads(program_text(traj, "json"))
    assert doc["format"] == "spcp-robot-path/1" and "singularities" in doc["not_checked"]
    for rows in (table.to_dict("records"), doc["poses"]):
        path = [r for r in rows if r["kind"] == "path"]
        # the move onto the first row is the approach's second move; then the rows
        first = [r for r in rows if r["kind"] == "approach"][-1]
        got = np.array([[r[k] for k in ("x_mm", "y_mm", "z_mm")] for r in [first, *path]])
        np.testing.assert_allclose(got, traj.position_m * 1e3, atol=POS_TOL_MM)
        t = np.array([r["t_s"] for r in [first, *path]])
        np.testing.assert_allclose(np.diff(t), np.diff(traj.t_s), rtol=SPEED_TOL, atol=1e-6)
        events = [(i - 1, e == "on") for i, e in enumerate(r["event"] for r in rows)
                  if isinstance(e, str) and e]
        assert events == expected_events(traj)


@pytest.fixture
def cli_dir(tmp_path):
    traj = raster_trajectory()
    traj.to_csv(tmp_path / "traj.csv")
    run = tmp_path / "run"
    run.mkdir()
    traj.to_csv(run / "best_trajectory.csv")
    raster_trajectory(2).to_csv(run / "best_trajectory_pass2.csv")
    (run / "summary.json").write_text(json.dumps(
        {"trajectories": {"1:green": "best_trajectory.csv",
                          "2:blue": "best_trajectory_pass2.csv"}}))
    return tmp_path


def test_cli_exports_a_trajectory_and_an_optimize_folder(cli_dir, capsys):
    d = cli_dir
    assert main(["export", str(d / "traj.csv"), "--format", "rapid", "--out",
                 str(d / "paint.mod"), "--tool", "0", "0", "180", "--wobj", "900", "0", "600",
                 "1", "0", "0", "0", "--gun-output", "doPaint"]) == 0
    prog = read_rapid((d / "paint.mod").read_text())
    assert prog.name == "paint" and "SetDO doPaint" in (d / "paint.mod").read_text()
    assert main(["export", str(d / "run"), "--format", "krl", "--out", str(d / "job.src")]) == 0
    one, two = read_krl((d / "job.src").read_text()), read_krl((d / "job_pass2.src").read_text())
    assert one.name == "job" and two.name == "job_pass2"
    check_round_trip(raster_trajectory(2), two, axis="x", standoff_mm=100.0,
                     approach_mm_s=200.0)
    out = capsys.readouterr().out
    assert "job_pass2.src" in out


@pytest.mark.parametrize("args, message", [
    (["--tool", "0", "0"], "--tool"),
    (["--tool", "0", "0", "1", "2", "0", "0", "0"], "unit length"),
    (["--standoff", "-1"], "--standoff"),
    (["--format", "krl", "--out", "{d}/bad-name.src"], "KRL"),
    (["--format", "krl", "--gun-output", "doGun"], "--gun-output"),
    (["--out", "{d}/cap/p.mod"], "capture folder"),
])
def test_cli_bad_inputs_exit_2(cli_dir, capsys, args, message):
    d = cli_dir
    (d / "cap").mkdir()
    (d / "cap" / "capture.json").write_text("{}")
    args = [a.format(d=d) for a in args]
    base = ["export", str(d / "traj.csv")]
    if "--format" not in args:
        base += ["--format", "rapid"]
    if "--out" not in args:
        base += ["--out", str(d / "p.mod")]
    assert main(base + args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("spcp export: ") and message in err[0]
    assert not (d / "p.mod").exists() and not (d / "bad-name.src").exists()


def test_write_program_is_atomic_and_names_the_program(tmp_path):
    traj = raster_trajectory()
    p = write_program(traj, tmp_path / "cell_7.src", "krl")
    assert read_krl(p.read_text()).name == "cell_7"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["cell_7.src"]


@pytest.fixture(scope="module")
def lure_trajectory():
    """The lure case 1's optimized trajectory, a small search with the shipped reference
    model (the full-size one is measured in docs/optimization.md)."""
    from spcp.experiments.lure_cases import lure_sample, prepare_case
    from spcp.experiments.reference import reference_model
    from spcp.planning.plan import PlanOptions, plan_on

    sample = lure_sample("case1", n_points=1500, seed=0)
    case, _ = prepare_case(reference_model(), sample, show_progress=False)
    found = plan_on(case, PlanOptions(pop_size=12, n_gen=4, seed=0, refine_iter=4))
    (traj,) = found.trajectories()
    assert traj is not None and len(traj) > 100 and (~traj.on).any() and traj.on.any()
    return traj


@pytest.mark.parametrize("fmt", ["rapid", "krl"])
def test_the_lure_trajectory_round_trips(lure_trajectory, fmt):
    traj = lure_trajectory
    opts = ExportOptions(tool=Frame((0.0, 0.0, 180.0)), wobj=Frame((900.0, 0.0, 400.0)),
                         standoff_m=0.08)
    text = program_text(traj, fmt, opts, name="lure1")
    prog = read_rapid(text) if fmt == "rapid" else read_krl(text)
    err = check_round_trip(traj, prog, axis="z" if fmt == "rapid" else "x",
                           standoff_mm=80.0, approach_mm_s=200.0)
    print(fmt, f"{len(traj)} poses, {len(prog.events)} gun switches", err)
    assert err["pos_mm"] < POS_TOL_MM and err["angle_deg"] < ANGLE_TOL_DEG
    assert err["speed"] < SPEED_TOL
