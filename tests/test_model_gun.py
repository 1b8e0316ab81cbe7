"""The gun travels with the model: ingest -> train -> optimize / predict use it; mixed guns
need --gun (issue 14)."""
from __future__ import annotations

import json

import pytest

from spcp.cli import main
from spcp.physics.guns import gun_to_dict


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def _optimize(model, cap, out, *extra):
    return main(["optimize", str(model), "--workpiece", str(cap / "pre.ply"), "--target",
                 str(cap / "post.ply"), "--paint", "red", "--control-points", "4", "--pop",
                 "6", "--gens", "2", "--height-bounds", "0.12", "0.28", "--speed-bounds",
                 "0.05", "0.3", "--out", str(out), *extra])


def test_gun_round_trip(small_capture, tmp_path, capsys):
    from spcp.ingest.capture import load_capture
    from spcp.models.gun import resolve_gun

    caps = [small_capture(id=f"g{i}", seed=i, n_points=900) for i in range(2)]
    data, model = tmp_path / "d.parquet", tmp_path / "m"
    assert main(["ingest", *map(str, caps), "--out", str(data), "--calibrate", "none"]) == 0
    assert main(["train", str(data), "--model", "lr", "--out", str(model)]) == 0
    doc = json.loads((model / "gun.json").read_text())
    want = gun_to_dict(load_capture(caps[0]).meta.gun)
    assert doc["gun"] == want and set(doc["captures"]) == {"g0", "g1"}
    assert gun_to_dict(resolve_gun(model)) == want
    capsys.readouterr()
    assert _optimize(model, caps[0], tmp_path / "opt") == 0
    assert (tmp_path / "opt" / "summary.json").is_file()
    assert main(["predict", str(model), str(caps[0]), "--out", str(tmp_path / "p.ply")]) == 0
    # --gun overrides the model's
    other = dict(want, radius_m=0.05)
    (tmp_path / "g.json").write_text(json.dumps({"gun": other}))
    assert gun_to_dict(resolve_gun(model, str(tmp_path / "g.json"))) == other


def test_mixed_guns_need_gun(small_capture, tmp_path, capsys):
    a = small_capture(id="mix-a", n_points=900)
    b = small_capture(id="mix-b", n_points=900, radius_true_m=0.05, seed=2)
    data, model = tmp_path / "d.parquet", tmp_path / "m"
    assert main(["ingest", str(a), str(b), "--out", str(data)]) == 0
    assert main(["train", str(data), "--model", "lr", "--out", str(model)]) == 0
    assert "different guns" in capsys.readouterr().out
    assert _optimize(model, a, tmp_path / "opt") == 2
    line = _one_line(capsys)
    assert line.startswith("spcp optimize: ") and "different guns" in line and "--gun" in line
    assert not (tmp_path / "opt").exists()
    assert main(["predict", str(model), str(a), "--out", str(tmp_path / "p.ply")]) == 2
    assert "different guns" in _one_line(capsys)
    # a capture id of the model picks its recorded gun
    assert _optimize(model, a, tmp_path / "opt2", "--gun", "mix-b") == 0


def test_model_without_gun_file_needs_gun(small_capture, tmp_path, capsys):
    a = small_capture(id="nogun", n_points=900)
    data, model = tmp_path / "d.parquet", tmp_path / "m"
    assert main(["ingest", str(a), "--out", str(data)]) == 0
    assert main(["train", str(data), "--model", "lr", "--out", str(model)]) == 0
    (model / "gun.json").unlink()
    capsys.readouterr()
    assert _optimize(model, a, tmp_path / "opt") == 2
    assert "gun.json" in _one_line(capsys)
    assert _optimize(model, a, tmp_path / "opt", "--gun", str(a)) == 0


@pytest.mark.parametrize("text", ["{", '{"format": "spcp-gun/1", "gun": null, "captures": {}}'])
def test_bad_gun_file(tmp_path, text):
    from spcp._plumbing.errors import InputError
    from spcp.models.gun import resolve_gun

    (tmp_path / "gun.json").write_text(text)
    with pytest.raises(InputError, match="gun"):
        resolve_gun(tmp_path)


def test_one_gun_at_two_heights_is_one_gun():
    from spcp.booth.protocols import nominal_gun
    from spcp.models.gun import common_gun

    g12, g16 = gun_to_dict(nominal_gun(0.12)), gun_to_dict(nominal_gun(0.16))
    assert g12 != g16
    assert common_gun({"a": g12, "b": g16}) == g12
    assert common_gun({"a": g12, "b": dict(g16, radius_m=0.05)}) is None
    assert common_gun({}) is None


def test_elliptic_guns_at_two_heights_are_one_gun_and_have_a_consensus():
    from spcp.models.gun import common_gun, consensus_gun
    from spcp.physics.guns import EllipticBetaGun, gun_from_dict

    def ell(h, roll=25.0, scale=1.0, beta=2.0):
        # The same cone at height h: A (0.16 / h)^2, radii 0.048 h / 0.16 and 0.0416 h / 0.16.
        return gun_to_dict(EllipticBetaGun(50.0 * (0.16 / h) ** 2 * scale, 0.30 * h,
                                           0.26 * h, roll, h, beta))

    g12, g16 = ell(0.12), ell(0.16)
    assert g12 != g16
    assert common_gun({"a": g12, "b": g16}) == g12
    assert common_gun({"a": g12, "b": ell(0.16, roll=-155.0)}) == g12     # roll mod 180
    assert common_gun({"a": g12, "b": ell(0.16, roll=35.0)}) is None
    assert common_gun({"a": g12, "b": ell(0.16, scale=1.05)}) is None
    assert common_gun({"a": g12, "b": ell(0.16, beta=3.0)}) is None
    assert common_gun({"a": g12, "b": gun_to_dict(EllipticBetaGun(
        50.0, 0.048, 0.0416 * 0.9, 25.0, 0.16))}) is None
    # A round ellipse is the same at any roll.
    r1 = gun_to_dict(EllipticBetaGun(50.0, 0.05, 0.05, 10.0, 0.16))
    r2 = gun_to_dict(EllipticBetaGun(50.0, 0.05, 0.05, 80.0, 0.16))
    assert common_gun({"a": r1, "b": r2}) == r1
    # The consensus: the median cone at the median height, rolls averaged across the wrap.
    cons = gun_from_dict(consensus_gun({"a": ell(0.16, roll=88.0), "b": ell(0.16, roll=-88.0),
                                        "c": ell(0.16, roll=90.0)}))
    assert isinstance(cons, EllipticBetaGun)
    assert cons.radius_m == pytest.approx(0.048) and cons.radius_minor_m == pytest.approx(0.0416)
    assert abs(abs(cons.roll_deg) - 90.0) < 1.0
    from spcp.booth.protocols import nominal_gun
    assert consensus_gun({"a": g12, "b": gun_to_dict(nominal_gun(0.16))}) is None  # mixed kinds
