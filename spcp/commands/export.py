"""``spcp export SOURCE --format {rapid,krl,csv,json} --out FILE``: a robot program.

SOURCE is a ``trajectory.csv`` (any trajectory in that format: ``spcp optimize``'s
``best_trajectory.csv``, a capture's own) or an ``spcp optimize`` output folder: its chosen
trajectory per paint pass (summary.json's ``trajectories``), the first pass to FILE and each
further one to ``FILE`` with ``_pass2``, ``_pass3``, ... before its suffix. The tool frame
(the TCP in the robot's flange frame) and the work-object frame (the trajectory's frame, the
camera frame, in the robot's world) are the user's: ``--tool`` and ``--wobj`` take X Y Z in
mm and optionally a unit quaternion QW QX QY QZ (default: identity). What the program does
not check (reachability, singularities, collisions) is in its header and in
docs/optimization.md (:mod:`spcp.export`).
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", metavar="SOURCE",
                   help="a trajectory.csv, or an spcp optimize output folder")
    p.add_argument("--format", required=True, choices=("rapid", "krl", "csv", "json"),
                   help="rapid: an ABB RAPID module (.mod); krl: a KUKA KRL source (.src); "
                        "csv / json: a table of TCP poses with gun events (spcp-robot-path/1)")
    p.add_argument("--out", required=True, metavar="FILE",
                   help="the program file (further paint passes: FILE_pass2, ...)")
    p.add_argument("--tool", type=float, nargs="+", metavar="V",
                   help="the TCP (nozzle) in the flange frame: X Y Z mm [QW QX QY QZ] "
                        "(default 0 0 0: the flange)")
    p.add_argument("--wobj", type=float, nargs="+", metavar="V",
                   help="the trajectory's (camera) frame in the robot's world: X Y Z mm "
                        "[QW QX QY QZ] (default: the world frame)")
    p.add_argument("--standoff", type=float, default=0.10, metavar="M",
                   help="approach and retract distance back along the spray axis, m (0.10)")
    p.add_argument("--approach-speed", type=float, default=0.20, metavar="M_S",
                   help="speed of the approach and retract moves, m/s (0.20)")
    p.add_argument("--gun-output", metavar="SIGNAL",
                   help="the gun's digital output: a RAPID signal name (default doGun) or a "
                        "KRL output number (default 1)")
    p.add_argument("--zone", type=float, default=1.0, metavar="MM",
                   help="fly-by zone of the path's moves, mm (1; 0: stop at every pose)")
    p.add_argument("--spray-axis", choices=("x", "z"),
                   help="the tool axis that sprays (default: z for rapid, csv and json, x for "
                        "krl, as KUKA's tools do)")


#: the library's parameter names and the flags they come from (errors name the flag)
FLAGS = {"standoff_m": "--standoff", "approach_speed_m_s": "--approach-speed",
         "zone_mm": "--zone", "spray_axis": "--spray-axis", "format": "--format",
         "tool": "--tool", "wobj": "--wobj"}


def _pass_path(out: Path, j: int) -> Path:
    return out if j == 0 else out.with_name(f"{out.stem}_pass{j + 1}{out.suffix}")


def sources(source: Path) -> list[tuple[str, Path]]:
    """(label, trajectory.csv) of each pass a source holds."""
    from spcp._plumbing.errors import InputError
    from spcp._plumbing.validate import read_json

    if not source.is_dir():
        return [("trajectory", source)]
    summary = source / "summary.json"
    if not summary.is_file():
        if (source / "trajectory.csv").is_file():  # a capture folder
            return [("trajectory", source / "trajectory.csv")]
        raise InputError(source, "neither a trajectory.csv nor an spcp optimize output folder "
                                 "(no summary.json)")
    doc = read_json(summary, what="an spcp optimize summary")
    names = doc.get("trajectories") if isinstance(doc, dict) else None
    if not isinstance(names, dict) or not names:
        raise InputError(summary, "no 'trajectories' entry (not an spcp optimize run?)")
    out = []
    for label, name in names.items():
        if name is None:
            continue  # a pass whose gun never opens: nothing to run
        if not isinstance(name, str) or Path(name).name != name:
            raise InputError(summary, f"bad trajectory file name {name!r}")
        out.append((str(label), source / name))
    if not out:
        raise InputError(summary, "the chosen solution never opens the gun: nothing to export")
    return out


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.validate import output_file
    from spcp.export import ExportOptions, Frame, write_program
    from spcp.physics.trajectory import Trajectory

    out = Path(args.out)
    passes = sources(Path(args.source))
    targets = [_pass_path(out, j) for j in range(len(passes))]
    for t in targets:
        output_file(t)
    trajs = [Trajectory.from_csv(p) for _, p in passes]
    gun = args.gun_output
    if gun is not None and args.format == "krl" and not (gun.isdigit() and 1 <= int(gun) <= 4096):
        from spcp._plumbing.errors import InputError
        raise InputError("--gun-output", f"a KRL output is a number 1-4096 ($OUT[n]), got {gun!r}")
    if gun is not None and args.format == "rapid" and not (
            gun[:1].isalpha() and all(c.isalnum() or c == "_" for c in gun) and len(gun) <= 32):
        from spcp._plumbing.errors import InputError
        raise InputError("--gun-output", f"a RAPID signal name is letters, digits and _ "
                                         f"(a letter first, at most 32), got {gun!r}")
    for (label, src), traj, target in zip(passes, trajs, targets):
        options = ExportOptions(tool=Frame.parse(args.tool, "--tool"),
                                wobj=Frame.parse(args.wobj, "--wobj"),
                                standoff_m=args.standoff, approach_speed_m_s=args.approach_speed,
                                gun_output=gun, zone_mm=args.zone, spray_axis=args.spray_axis,
                                source=f"{src.name} ({label})" if label != "trajectory"
                                else src.name)
        write_program(traj, target, args.format, options)
        print(f"wrote {target}: {args.format} program of {src} ({len(traj)} poses, "
              f"{traj.duration_s():.2f} s, gun on {traj.on_time_s():.2f} s)")
    return 0
