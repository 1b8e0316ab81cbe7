"""The reference model shipped for fast mode (spcp.experiments.reference) loads and predicts well."""
from __future__ import annotations

from pathlib import Path

from spcp.experiments import reference


def test_shipped_model_is_small_and_loads_without_code() -> None:
    files = sorted(p.name for p in reference.FOLDER.iterdir())
    assert files == ["gun.json", "model.json", "weights.safetensors"]
    assert sum(p.stat().st_size for p in reference.FOLDER.iterdir()) < 3_000_000
    model = reference.reference_model()
    assert model.name == reference.KIND == "km" and model.normalization is not None
    # its gun.json: the calibrated guns of its captures (they differ, so one is named; the
    # editor of notebook 09 takes the lure capture's)
    import json

    from spcp.models.gun import resolve_gun

    doc = json.loads((reference.FOLDER / "gun.json").read_text(encoding="utf-8"))
    assert doc["format"] == "spcp-gun/1" and "L-1" in doc["captures"]
    assert resolve_gun(reference.FOLDER, "L-1").height_m == doc["captures"]["L-1"]["height_m"]


def test_beats_the_linear_baseline_on_a_fresh_booth_capture(tmp_path: Path) -> None:
    """On captures of another seed than its own (fresh sensor noise and spray errors),
    predicted whole as spcp predict does (its own gun.json, no fit to them), the reference
    model is well below a linear regression fitted to those very captures and predicting
    them the same way, and within reach of the booth's physics floor."""
    from spcp.booth import write_group
    from spcp.experiments.new_parts import score_captures
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset
    from spcp.ingest.palette import load_palette
    from spcp.models.gun import write_model_gun
    from spcp.models.train import train_model

    palette = load_palette()
    folders = write_group("A", tmp_path / "A", seed=7, points=800, only=["1-9", "1-19"])
    df, norm = build_dataset([load_capture(f, palette) for f in folders], seed=7,
                             calibrate="profile", palette=palette)
    lr, _ = train_model("lr", df, norm, palette, seed=0)
    lr.save(tmp_path / "lr")
    write_model_gun(tmp_path / "lr", df.attrs["spcp"])
    ref = score_captures(reference.FOLDER, folders)
    linear = score_captures(tmp_path / "lr", folders)
    # on the whole spots the spraying's errors at the rim dominate both; where they do not
    # (the core points) the color model's own error shows
    assert ref["rmse"] < linear["rmse"], (ref["rmse"], linear["rmse"])
    assert ref["core_rmse"] < 0.5 * linear["core_rmse"], (ref["core_rmse"], linear["core_rmse"])
    assert ref["ratio"] < 2.0, ref["ratio"]
