"""write_group's ``pattern``: another true gun changes the film and nothing a rig records;
the default (None) is today's gun, byte for byte."""
from __future__ import annotations

import json

import numpy as np

from spcp.booth import write_group
from spcp.booth.deposition import SprayPattern

HELD_OUT = SprayPattern(weights=(1.0,), sigmas=(0.45,), tan_major=0.28, tan_minor=0.25,
                        roll_deg=-40.0)


def _truth(folder):
    with np.load(folder / "truth.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_pattern_changes_the_truth_and_the_default_does_not(tmp_path):
    kw = {"seed": 3, "points": 300, "only": ["1-1"]}
    plain = write_group("A", tmp_path / "plain", **kw)[0]
    none = write_group("A", tmp_path / "none", pattern=None, **kw)[0]
    same_gun = write_group("A", tmp_path / "same", pattern=SprayPattern(), **kw)[0]
    other = write_group("A", tmp_path / "other", pattern=HELD_OUT, **kw)[0]

    # None is the default gun: every file the same bytes, and no pattern record
    for name in ("capture.json", "pre.ply", "post.ply", "trajectory.csv", "truth.npz"):
        assert (plain / name).read_bytes() == (none / name).read_bytes(), name
    t0 = _truth(plain)
    assert "spray_pattern" not in t0 and t0["thickness_um"].max() > 0
    # the default gun given explicitly: the same film, and the record says which gun
    t1 = _truth(same_gun)
    np.testing.assert_array_equal(t1["thickness_um"], t0["thickness_um"])
    record = json.loads(t1["spray_pattern"].reshape(-1)[0])
    assert record["weights"] == list(SprayPattern().weights)

    # another gun: another film and colors, the same scan and the same recorded capture
    t2 = _truth(other)
    assert json.loads(t2["spray_pattern"].reshape(-1)[0])["roll_deg"] == -40.0
    np.testing.assert_array_equal(t2["surface_m"], t0["surface_m"])
    assert (other / "capture.json").read_bytes() == (plain / "capture.json").read_bytes()
    assert (other / "trajectory.csv").read_bytes() == (plain / "trajectory.csv").read_bytes()
    painted = (t0["thickness_um"] > 0.01) | (t2["thickness_um"] > 0.01)
    rel = np.abs(t2["thickness_um"] - t0["thickness_um"])[painted] / t0["thickness_um"].max()
    assert painted.sum() > 20 and np.median(rel) > 0.01
    assert not np.array_equal(t2["painted_rgb"], t0["painted_rgb"])
    assert (other / "post.ply").read_bytes() != (plain / "post.ply").read_bytes()
