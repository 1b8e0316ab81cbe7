"""``spcp simulate CAPTURE_DIR --out thickness.npy``: simulated film thickness (Eq. 3-6).

Writes the thickness in um at each point of the capture's post cloud (or pre cloud with
``--cloud pre``), in file order, as a float64 ``.npy`` array, using the gun in capture.json and
the capture's trajectory (or ``--trajectory CSV``).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from spcp.errors import InputError
from spcp.fileio import atomic_path
from spcp.validate import finite_array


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
    (:func:`spcp.validate.output_file`).
    """
    from spcp.validate import output_file

    for cap in captures:
        try:
            inside = out.resolve().is_relative_to(Path(cap).resolve())
        except (OSError, RuntimeError):
            inside = False
        if inside:
            raise InputError(out, "refusing to write inside a capture folder")
    output_file(out)


class NormalsHelper:
    """A forked process that imports open3d while this one loads the capture (issue 12).

    open3d's import (~0.4 s) and its normal estimation (~0.5 s on 189k points) hold the GIL,
    so a thread cannot overlap them with anything; a process can. The child is forked before
    this process imports scipy or reads a cloud, imports open3d, then waits for one request
    (points, radius, k) on a pipe and answers with :func:`spcp.lazy_open3d.hybrid_normals`'s
    result: the same function, on the same numbers, as in-process. The radius and the
    orientation stay in :func:`spcp.capture.estimate_normals`, which this helper only serves
    as its ``fit``. Where there is no fork (or other threads run, as under a test runner) the
    command runs the fit in-process: :meth:`start` returns None.
    """

    def __init__(self, pid: int, send: int, recv: int) -> None:
        self.pid, self._send, self._recv = pid, send, recv

    @classmethod
    def start(cls) -> NormalsHelper | None:
        import os
        import sys
        import threading

        if not hasattr(os, "fork") or sys.platform != "linux" or threading.active_count() > 1:
            return None
        req_r, req_w = os.pipe()
        ans_r, ans_w = os.pipe()
        try:
            pid = os.fork()
        except OSError:
            for fd in (req_r, req_w, ans_r, ans_w):
                os.close(fd)
            return None
        if pid == 0:  # the child: never returns
            os.close(req_w)
            os.close(ans_r)
            cls._serve(req_r, ans_w)
        os.close(req_r)
        os.close(ans_w)
        return cls(pid, req_w, ans_r)

    @staticmethod
    def _serve(req: int, ans: int) -> None:
        import os

        code = 1
        try:
            import numpy as np

            from spcp.lazy_open3d import hybrid_normals, import_open3d

            import_open3d()
            with os.fdopen(req, "rb") as r, os.fdopen(ans, "wb") as w:
                head = r.read(24)
                if len(head) == 24:
                    n, radius, k = np.frombuffer(head, dtype="<i8", count=1)[0], \
                        np.frombuffer(head, dtype="<f8", count=1, offset=8)[0], \
                        np.frombuffer(head, dtype="<i8", count=1, offset=16)[0]
                    pts = np.frombuffer(r.read(int(n) * 24), dtype="<f8").reshape(-1, 3)
                    if len(pts) == n:
                        w.write(np.ascontiguousarray(
                            hybrid_normals(pts, float(radius), int(k)), dtype="<f8").tobytes())
                        code = 0
        except BaseException:  # noqa: BLE001 - the parent sees a short answer and fits itself
            code = 1
        finally:
            os._exit(code)

    def fit(self, points_m, radius_m: float, k: int):  # type: ignore[no-untyped-def]
        """``estimate_normals``'s ``fit``: the child's answer, or the in-process fit."""
        import os

        import numpy as np

        from spcp.lazy_open3d import hybrid_normals

        pts = np.ascontiguousarray(points_m, dtype="<f8")
        want = pts.shape[0] * 24
        data = b""
        try:
            with os.fdopen(self._send, "wb") as w:
                self._send = -1
                w.write(np.array([pts.shape[0]], "<i8").tobytes()
                        + np.array([radius_m], "<f8").tobytes()
                        + np.array([k], "<i8").tobytes() + pts.tobytes())
            with os.fdopen(self._recv, "rb") as r:
                self._recv = -1
                data = r.read(want)
        except OSError:
            data = b""
        if len(data) != want:  # the child failed: do it here, as without a helper
            return hybrid_normals(pts, radius_m, k)
        return np.frombuffer(data, dtype="<f8").reshape(-1, 3).copy()

    def close(self) -> None:
        """End the child (at once if it has not answered) and reap it."""
        import os
        import signal

        for fd in (self._send, self._recv):
            if fd >= 0:
                os.close(fd)
        self._send = self._recv = -1
        try:
            if os.waitpid(self.pid, os.WNOHANG) == (0, 0):
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
        except (ChildProcessError, ProcessLookupError):
            pass


def run(args: argparse.Namespace) -> int:
    from spcp.lazy_scipy import defer_spatial

    defer_spatial()  # the kd-tree is all this command takes from scipy.spatial (issue 12)
    helper = NormalsHelper.start()  # before the imports below, which it overlaps
    try:
        import numpy as np

        from spcp.capture import estimate_normals, load_capture
        from spcp.dataset import capture_thickness_um
        from spcp.palette import load_palette
        from spcp.trajectory import Trajectory

        out = Path(args.out)
        check_output(out, [Path(args.capture)])
        capture = load_capture(args.capture, load_palette(args.palette))
        traj = Trajectory.from_csv(args.trajectory) if args.trajectory else None
        if args.cloud not in ("post", "pre"):
            raise InputError("--cloud", f"must be 'post' or 'pre', got {args.cloud!r}")
        cloud = capture.post if args.cloud == "post" else capture.pre
        normals = estimate_normals(cloud.points_m, fit=helper.fit if helper else None)
    finally:
        if helper is not None:
            helper.close()
    t = capture_thickness_um(capture, cloud=args.cloud, trajectory=traj,
                             trajectory_source=args.trajectory, normals=normals)
    finite_array(t, "simulated thickness", out)
    with atomic_path(out) as tmp, open(tmp, "wb") as f:
        np.save(f, t)
    print(f"wrote {out}: thickness of {len(t)} {args.cloud} points, "
          f"{int((t > 0).sum())} painted, max {t.max():.3g} um")
    return 0
