"""``spcp simulate CAPTURE_DIR --out thickness.npy``: simulated film thickness (Eq. 3-6).

Writes the thickness in um at each point of the capture's post cloud (or pre cloud with
``--cloud pre``), in file order, as a float64 ``.npy`` array, using the gun in capture.json and
the capture's trajectory (or ``--trajectory CSV``). Points the reader dropped as outliers
(:func:`spcp.ingest.clouds.drop_outliers`) get 0 and are counted in the output line. The
cloud's normals are estimated toward the camera, or, for a capture whose capture.json names its
workpiece mesh (``"workpiece": {"mesh": FILE}``, as ``spcp booth paint`` writes for a mesh
part), taken from the mesh's faces (:func:`spcp.ingest.mesh.normals_at`).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import atomic_path
from spcp._plumbing.validate import finite_array


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", metavar="CAPTURE_DIR", help="an spcp-capture/1 folder")
    parser.add_argument("--out", required=True, metavar="NPY",
                        help="output .npy file: (N,) float64 thickness, um, per cloud point")
    parser.add_argument("--cloud", choices=("post", "pre"), default="post",
                        help="cloud to simulate on (default post, the dataset's points)")
    parser.add_argument("--trajectory", metavar="CSV", default=None,
                        help="use this trajectory.csv instead of the capture's own")
    parser.add_argument("--palette", metavar="FILE", default=None,
                        help="palette JSON with extra paint names (default: built-in paints)")


def check_output(out: Path, captures: list[Path]) -> None:
    """Refuse an output inside any capture folder, a folder, a device or another non-file.

    ``captures`` (the command's input captures) are refused as destinations even before
    they hold capture.json; every other capture folder is found by its capture.json
    (:func:`spcp._plumbing.validate.output_file`).
    """
    from spcp._plumbing.validate import output_file

    for cap in captures:
        try:
            inside = out.resolve().is_relative_to(Path(cap).resolve())
        except (OSError, RuntimeError):
            inside = False
        if inside:
            raise InputError(out, "refusing to write inside a capture folder")
    output_file(out)


#: the library's parameter names and the flags they come from (errors name the flag)
FLAGS = {"cloud": "--cloud"}


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.lazy_scipy import defer_spatial

    defer_spatial()  # the kd-tree is all this command takes from scipy.spatial (issue 12)
    import numpy as np

    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import capture_thickness_um
    from spcp.ingest.mesh import capture_mesh, normals_at
    from spcp.ingest.palette import load_palette
    from spcp.physics.trajectory import Trajectory

    out = Path(args.out)
    check_output(out, [Path(args.capture)])
    capture = load_capture(args.capture, load_palette(args.palette))
    traj = Trajectory.from_csv(args.trajectory) if args.trajectory else None
    mesh = capture_mesh(capture.path, capture.meta.extra)
    normals = None
    if mesh is not None:
        normals = normals_at(mesh, (capture.post if args.cloud == "post" else capture.pre)
                             .points_m)
    t = capture_thickness_um(capture, cloud=args.cloud, trajectory=traj,
                             trajectory_source=args.trajectory, normals=normals)
    kept = (capture.post if args.cloud == "post" else capture.pre).kept
    if kept is not None:  # outliers dropped on reading: 0 there, the file's order kept
        full = np.zeros(len(kept))
        full[kept] = t
        t = full
    finite_array(t, "simulated thickness", out)
    with atomic_path(out) as tmp, open(tmp, "wb") as f:
        np.save(f, t)
    print(f"wrote {out}: thickness of {len(t)} {args.cloud} points, "
          f"{int((t > 0).sum())} painted, max {t.max():.3g} um"
          + (f" ({int((~kept).sum())} outlier(s) not simulated: 0)" if kept is not None
             else ""))
    return 0
