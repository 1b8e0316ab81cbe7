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
    """On captures of another seed than its own (fresh sensor noise and spray errors), the
    reference model is well below a linear regression fitted to those very captures."""
    from spcp.booth import write_group
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset
    from spcp.ingest.palette import load_palette
    from spcp.models.evaluation import evaluate_model
    from spcp.models.metrics import rmse
    from spcp.models.train import train_model

    palette = load_palette()
    folders = write_group("A", tmp_path / "A", seed=7, points=800, only=["1-9", "1-19"])
    df, norm = build_dataset([load_capture(f, palette) for f in folders], seed=7,
                             calibrate=True, palette=palette)
    # predict_painted scales the raw thickness with the model's own normalization (Eq. 11)
    pred = reference.reference_model().predict_painted(
        df[["base_r", "base_g", "base_b"]].to_numpy(), df["thickness_um"].to_numpy(),
        df["paint_class"].to_numpy())
    ref = rmse(pred, df[["painted_r", "painted_g", "painted_b"]].to_numpy())
    lr, _ = train_model("lr", df, norm, palette, seed=0)
    linear = evaluate_model(lr, df, None)["rmse"]
    assert ref < 0.7 * linear, (ref, linear)
    assert ref < 0.2
