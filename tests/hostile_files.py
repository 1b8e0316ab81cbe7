"""Writers of files the library refuses to write itself (NaN clouds, damaged PLY), for tests."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def write_binary_ply(path, points, rgb8, *, declared: int | None = None,
                     cut_bytes: int = 0) -> Path:
    """A binary little-endian PLY of double x, y, z and uchar colors holding any values.

    ``declared`` overrides the vertex count in the header; ``cut_bytes`` drops that many bytes
    from the end of the file (a cut-short copy).
    """
    points = np.asarray(points, dtype=float)
    rgb8 = np.asarray(rgb8, dtype=np.uint8)
    rows = np.zeros(len(points), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"),
                                        ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for i, k in enumerate("xyz"):
        rows[k] = points[:, i]
    for i, k in enumerate(("red", "green", "blue")):
        rows[k] = rgb8[:, i]
    n = len(points) if declared is None else declared
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {n}\n"
              "property double x\nproperty double y\nproperty double z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    data = header.encode("ascii") + rows.tobytes()
    path = Path(path)
    path.write_bytes(data[:len(data) - cut_bytes] if cut_bytes else data)
    return path


def write_ascii_ply(path, rows: list[str], *, declared: int | None = None) -> Path:
    """An ASCII PLY with float x, y, z and uchar colors; ``rows`` are the vertex lines."""
    n = len(rows) if declared is None else declared
    header = ("ply\nformat ascii 1.0\n"
              f"element vertex {n}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    path = Path(path)
    path.write_text(header + "".join(r + "\n" for r in rows))
    return path
