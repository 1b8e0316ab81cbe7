"""The comparison run: Tables 3, 4, 6 and Fig. 13 files, paper columns, both groups combined."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from factories import synthetic_dataset

from spcp.experiments import comparison
from spcp.figures import tables
from spcp.models.protocol import MODEL_KINDS

FAST = {"spcp-ann": {"width": 8, "hidden": 16, "blocks": 1}, "mlp": {"hidden": [16, 16]},
        "mlp-pso": {"hidden_range": [4, 16]}, "adaboost": {"n_estimators": 5},
        "rf": {"n_estimators": 5}, "svr": {"max_train": 200}}


@pytest.fixture(scope="module")
def small_settings():
    """Shrink the comparison's models so the whole run takes a few seconds."""
    orig = comparison.comparison_settings

    def settings(quick=False, epochs=None):
        s = orig(True, 2)
        for k, v in FAST.items():
            s[k] = {**s[k], **v}
        return s
    comparison.comparison_settings = settings
    yield
    comparison.comparison_settings = orig


@pytest.fixture(scope="module")
def runs(small_settings, tmp_path_factory):
    from spcp.ingest.dataset import write_dataset

    out = {}
    for group, seed in (("A", 0), ("B", 1)):
        df, norm, pal = synthetic_dataset(1500, seed=seed)
        d = tmp_path_factory.mktemp(f"cmp{group}")
        write_dataset(d / "in.parquet", df, norm, pal)
        out[group] = (d, comparison.run_comparison(group, d / "out", dataset_path=d / "in.parquet",
                                               quick=True, seed=0))
    return out


def test_run_comparison_writes_tables_and_figure(runs):
    folder, res = runs["A"]
    out = folder / "out"
    for stem in ("table3", "table4", "table6"):
        assert (out / f"{stem}.csv").is_file() and (out / f"{stem}.md").is_file()
    assert (out / "fig13.png").stat().st_size > 10_000
    assert set(res["metrics"]) == set(MODEL_KINDS)
    assert res["ranking"][0] == min(res["metrics"], key=lambda k: res["metrics"][k]["rmse"])
    assert json.loads((out / "comparison.json").read_text())["ranking"] == res["ranking"]
    for kind in MODEL_KINDS:
        assert (out / "models" / kind / "model.json").is_file()


def test_tables_hold_our_numbers_and_the_papers(runs):
    folder, res = runs["A"]
    t4 = pd.read_csv(folder / "out" / "table4.csv")
    assert list(t4["Model"]) == [tables.LABELS[k] for k in tables.NETWORKS]
    row = t4[t4["Model"] == "Ours (SPCP-ANN)"].iloc[0]
    assert row["RMSE"] == pytest.approx(res["metrics"]["spcp-ann"]["rmse"])
    assert row["RMSE (paper)"] == 0.0288 and row["MRE % (paper)"] == 7.743
    t6 = pd.read_csv(folder / "out" / "table6.csv")
    assert list(t6["Model"]) == ["LR", "AdaBoost", "SVR", "Random Forest", "Ours (SPCP-ANN)",
                                 tables.LABELS["km"]]
    assert t6.set_index("Model").loc["LR", "RMSE (paper)"] == 0.1655
    assert "subsample of 200" in t6.set_index("Model").loc["SVR", "Note"]
    t3 = pd.read_csv(folder / "out" / "table3.csv").set_index("Model")
    pso = res["models"]["mlp-pso"]
    assert t3.loc["Single-hidden-layer MLP with PSO", "Parameters"] == pso["n_parameters"]
    assert str(t3.loc["Ours (SPCP-ANN)", "Learning rate (paper)"]) == "0.001"
    md = (folder / "out" / "table6.md").read_text()
    assert md.startswith("| Dataset | Model |") and "0.1655" in md


def test_combined_has_both_groups(runs, tmp_path):
    both = {g: comparison.load_comparison(runs[g][0] / "out") for g in ("A", "B")}
    files = comparison.write_combined(both, tmp_path)
    assert len(files) == 7
    t4 = pd.read_csv(tmp_path / "table4.csv")
    assert list(t4["Dataset"].unique()) == ["A", "B"]
    b = t4[(t4["Dataset"] == "B") & (t4["Model"] == "Ours (SPCP-ANN)")].iloc[0]
    assert b["RMSE (paper)"] == 0.0177
    fig = tables.fig13(both)
    assert len(fig.axes) == 2 and fig.axes[1].get_title().startswith("Group B (mean of 3 seeds")
    assert fig.axes[0].get_xlabel() == "epoch"


def test_spread_is_computed_from_the_per_seed_runs(runs):
    folder, res = runs["A"]
    assert res["seeds"] == [0, 1, 2] and len(res["runs"]) == 3
    # each run has its own split and its own training: three different results
    assert [r["split_seed"] for r in res["runs"]] == ["dataset", 1, 2]
    for kind in ("spcp-ann", "rf", "lr"):
        values = [r["metrics"][kind]["rmse"] for r in res["runs"]]
        assert len(set(values)) == 3, (kind, values)
        sp = res["spread"][kind]["rmse"]
        assert sp["values"] == values
        assert sp["mean"] == pytest.approx(np.mean(values))
        assert sp["std"] == pytest.approx(np.std(values, ddof=1))
        assert (sp["min"], sp["max"]) == (min(values), max(values))
        assert res["metrics"][kind]["rmse"] == pytest.approx(np.mean(values))
    # the tables show that spread
    t4 = pd.read_csv(folder / "out" / "table4.csv").set_index("Model")
    ann = [r["metrics"]["spcp-ann"]["rmse"] for r in res["runs"]]
    row = t4.loc["Ours (SPCP-ANN)"]
    assert row["RMSE std"] == pytest.approx(np.std(ann, ddof=1))
    assert row["RMSE max"] == pytest.approx(max(ann)) and row["Seeds"] == 3
    md = (folder / "out" / "table6.md").read_text()
    assert "over 3 seeds" in md and "Group A:" in md
    # the other seeds' models are saved beside the first seed's
    assert (folder / "out" / "runs" / "seed2" / "models" / "rf" / "model.json").is_file()


def test_rerun_reuses_the_seed_runs(runs, small_settings):
    folder, res = runs["A"]
    stamps = {p.name: p.read_bytes() for p in (folder / "out" / ".stamps").glob("seed-*.json")}
    assert sorted(stamps) == ["seed-0.json", "seed-1.json", "seed-2.json"]
    again = comparison.run_comparison("A", folder / "out", dataset_path=folder / "in.parquet",
                                      quick=True, seed=0)
    assert again["spread"] == res["spread"]
    assert {p.name: p.read_bytes() for p in (folder / "out" / ".stamps").glob("seed-*.json")
            } == stamps


def test_ranking_is_stated_only_where_the_spread_separates():
    from spcp.experiments.spread import ranking_sentence, ranks_above, summarize

    a, b, c = summarize([0.10, 0.11, 0.12]), summarize([0.13, 0.14, 0.15]), \
        summarize([0.115, 0.125, 0.135])
    assert ranks_above(a, b) and not ranks_above(b, a)
    assert not ranks_above(a, c) and not ranks_above(c, b)      # ranges overlap
    assert not ranks_above(summarize([0.1]), summarize([0.2]))  # one seed: no spread
    text = ranking_sentence({"x": b, "y": a, "z": c}, {"x": "X", "y": "Y", "z": "Z"})
    assert text.index("Y 0.1100") < text.index("Z 0.1250") < text.index("X 0.1400")
    assert "do not separate Y from Z" in text and "Y ranks above X" in text
    assert "Z ranks above" not in text
    assert "Not separated (ranges overlap): Z and X" in text
    clear = ranking_sentence({"x": b, "y": a})
    assert "y ranks first" in clear and "Not separated" not in clear
    with pytest.raises(ValueError):
        summarize([])


def test_markdown_cells():
    df = pd.DataFrame({"a": [0.123456, np.nan], "b": ["x|y", "z"]})
    assert tables.to_markdown(df).splitlines() == ["| a | b |", "|---|---|",
                                                  "| 0.1235 | x\\|y |", "|  | z |"]


@pytest.mark.slow
def test_booth_run_with_noise_floor(tmp_path):
    """The real chain on a small booth group: captures -> dataset -> models -> noise floor."""
    res = comparison.run_comparison("A", tmp_path, quick=True, seed=0, epochs=1,
                                kinds=("lr", "rf"))
    nf = res["noise_floor"]
    assert nf is not None and 0 < nf["rmse"] < res["metrics"]["lr"]["rmse"]
    t6 = pd.read_csv(tmp_path / "table6.csv")
    assert tables.FLOOR_LABEL in set(t6["Model"])
    # a rerun reuses the same captures (the stage stamp); another seed writes them again
    stamp = tmp_path / ".stamps" / "booth.json"
    before = stamp.read_bytes()
    again = comparison.run_comparison("A", tmp_path, quick=True, seed=0, epochs=1, kinds=("lr",))
    assert again["metrics"]["lr"] == res["metrics"]["lr"] and stamp.read_bytes() == before
    other = comparison.run_comparison("A", tmp_path, quick=True, seed=1, kinds=("lr",))
    assert json.loads(stamp.read_text())["options"]["seed"] == 1
    assert other["metrics"]["lr"] != res["metrics"]["lr"]
