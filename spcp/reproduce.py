"""``spcp reproduce``: regenerate every table and figure of the paper into one folder.

The work is a chain of stages (booth captures -> datasets -> model comparison -> figures ->
optimization), each writing its own sub-folder of ``out``. A stage is finished when its
outputs exist and its stamp file ``out/.stamps/<stage>.json`` records the same options (sizes,
seed, version) and the same upstream runs; a rerun reuses finished stages and redoes the rest
(``force=True`` redoes everything). Every file is written atomically and the stamp last, so
an interrupted stage is never taken for a finished one: the next run redoes it.
``index.html`` and ``README.md`` list every table and figure in the paper's order, one
sentence each. See docs/reproduce.md.
"""
from __future__ import annotations

import hashlib
import html
import json
import os
import re
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from spcp.errors import InputError
from spcp.fileio import write_text
from spcp.progress import pbar

STAMPS = ".stamps"


@dataclass(frozen=True)
class Sizes:
    """How much work each stage does.

    Attributes:
        name: "full", "quick" or "tiny" (tests).
        points: per booth group, points per capture (missing or None: the booth's default).
        only: per booth group, the capture ids to write (missing or None: the whole protocol).
        epochs: network epochs (None: the comparison's default for the mode).
        quick: passed on to the model comparison and the optimization (their reduced mode).
        optimize: overrides of ``run_lure_case``'s ``pop_size``, ``n_gen``, ``n_points``.
    """

    name: str
    points: dict[str, int | None] = field(default_factory=dict)
    only: dict[str, tuple[str, ...] | None] = field(default_factory=dict)
    epochs: int | None = None
    quick: bool = False
    optimize: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class Stage:
    """One step of the run.

    Attributes:
        name: stamp name, also used in progress and logs.
        title: what the stage does, for the log.
        outputs: paths relative to ``out`` that must exist for the stage to count as finished.
        deps: names of the stages whose outputs it reads.
        run: ``run(ctx) -> dict`` does the work; the dict (JSON-able) is kept in the stamp and
            may hold ``entries`` for the index (see :func:`write_index`).
    """

    name: str
    title: str
    outputs: tuple[str, ...]
    deps: tuple[str, ...]
    run: Callable[["Context"], dict]


@dataclass
class Context:
    """What a stage's ``run`` sees: the output folder, the sizes and the seed."""

    out: Path
    sizes: Sizes
    seed: int
    infos: dict[str, dict] = field(default_factory=dict)

    def fresh(self, rel: str) -> Path:
        """``out/rel`` emptied and created, for a stage that is about to (re)write it.

        A stage's folder counts only once its stamp is written (after the stage returns), so
        an interrupted stage is found unfinished and redone from an empty folder.
        """
        target = self.out / rel
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()
        target.mkdir(parents=True)
        return target


@dataclass(frozen=True)
class StageReport:
    """How one stage went: ``reused`` or ``ran``, the seconds it took this time (0 when reused),
    its info, and the seconds it took and the time it finished when it was built."""

    name: str
    status: str
    seconds: float
    info: dict
    built_s: float = 0.0
    finished: str = ""


def _claim(out: Path) -> None:
    """Refuse an existing folder that holds other things than an earlier reproduce run."""
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / STAMPS).is_dir():
        raise InputError(out, "is not empty and holds no earlier 'spcp reproduce' run; "
                         "name a new or empty folder")
    (out / STAMPS).mkdir(parents=True, exist_ok=True)


def _read_stamp(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def run_stages(out: str | os.PathLike, stages: list[Stage], *, sizes: Sizes, seed: int = 0,
               force: bool = False, log: Callable[[str], None] | None = None
               ) -> list[StageReport]:
    """Run the stages in order, reusing the finished ones.

    Args:
        out: output folder; created if missing. A non-empty folder that is not an earlier run
            is refused (InputError), so nobody's files get replaced.
        stages: in dependency order.
        sizes, seed: recorded in every stamp; a change reruns the stages.
        force: rerun every stage.
        log: called with one line per stage (e.g. ``print``).
    Returns:
        One :class:`StageReport` per stage.
    """
    out = Path(out)
    _claim(out)
    # through JSON, so that it compares equal to a stamp read back (tuples become lists)
    options = json.loads(json.dumps({"sizes": asdict(sizes), "seed": int(seed),
                                     "version": _version()}))
    ctx = Context(out, sizes, int(seed))
    run_ids: dict[str, str] = {}
    reports = []
    bar = pbar(stages, total=len(stages), desc="reproduce")
    for stage in bar:
        bar.set_postfix_str(stage.name)
        stamp_path = out / STAMPS / f"{stage.name}.json"
        deps = {d: run_ids[d] for d in stage.deps}
        stamp = _read_stamp(stamp_path)
        fresh = (not force and stamp is not None and stamp.get("options") == options
                 and stamp.get("deps") == deps
                 and all((out / o).exists() for o in stage.outputs))
        if fresh:
            status, seconds, info = "reused", 0.0, stamp.get("info", {})
        else:
            stamp_path.unlink(missing_ok=True)
            t0 = time.perf_counter()
            # as a reused stage would see it: read back from JSON
            info = json.loads(json.dumps(stage.run(ctx) or {}, default=_jsonable))
            seconds = time.perf_counter() - t0
            missing = [o for o in stage.outputs if not (out / o).exists()]
            if missing:
                raise RuntimeError(f"stage {stage.name} did not write {missing}")
            stamp = {"stage": stage.name, "options": options, "deps": deps, "info": info,
                     "seconds": round(seconds, 3),
                     "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
            # unique per run (not per content): what reads this stage's outputs reruns after
            # it, even when the stage wrote the same things again
            stamp["run_id"] = hashlib.sha256(
                json.dumps(stamp, sort_keys=True, default=str).encode()
                + os.urandom(16)).hexdigest()[:16]
            write_text(stamp_path, json.dumps(stamp, indent=1, sort_keys=True))
            status = "ran"
        run_ids[stage.name] = stamp["run_id"]
        ctx.infos[stage.name] = info
        reports.append(StageReport(stage.name, status, seconds, info,
                                   float(stamp.get("seconds", 0.0)), stamp.get("finished", "")))
        if log is not None:
            log(f"{stage.name:<12} {status:<6} {seconds:7.1f} s  {stage.title}")
    return reports


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _version() -> str:
    from spcp import __version__

    return __version__


# --------------------------------------------------------------------------- sizes
GROUPS = ("A", "B", "lure")
#: Fig. 12's captures (Table 1: green base + red paint, red + blue, white + green; 12 cm)
FIG12_IDS = ("1-9", "1-19", "1-17")
#: Fig. 11's capture: green base, red paint, 12 cm
FIG11_ID = "1-9"
#: the paper's order of the outputs in the index
PAPER_ORDER = ("Fig. 11", "Fig. 12", "Table 3", "Fig. 13", "Table 4", "Table 6", "Fig. 14",
               "Fig. 15", "Fig. 16", "Fig. 17", "Fig. 18")

#: network epochs in --quick
QUICK_EPOCHS = 20

SIZES: dict[str, Sizes] = {
    # The whole protocols at the booth's default sampling, every model at its default size.
    "full": Sizes("full", only={g: None for g in GROUPS}),
    # Both heights of Fig. 12's three pairs, two of group B's six experiments, fewer points,
    # the comparison's and the optimization's quick modes; on these few rows the networks
    # can afford QUICK_EPOCHS (the comparison's own quick mode, 4 epochs, leaves them far
    # from converged, which would make Figs. 11-15 show an untrained model).
    "quick": Sizes("quick", points={"A": 1500, "B": 1500, "lure": 3000},
                   only={"A": ("1-9", "1-10", "1-17", "1-18", "1-19", "1-20"),
                         "B": ("2-1", "2-4"), "lure": None},
                   epochs=QUICK_EPOCHS, quick=True),
    # Smoke test of the whole chain (tests/test_reproduce.py).
    "tiny": Sizes("tiny", points={"A": 500, "B": 500, "lure": 800},
                  only={"A": FIG12_IDS, "B": ("2-1",), "lure": None}, epochs=2, quick=True,
                  optimize={"pop_size": 8, "n_gen": 2, "n_points": 1200}),
}


#: training rows a `model*` stage's SPCP-ANN sees in all (epochs x rows), at most
MODEL_ROWS = 2_000_000


def _capture_dirs(ctx: Context, group: str) -> list[Path]:
    return [ctx.out / "captures" / group / c for c in ctx.infos["booth"]["captures"][group]]


def _network_epochs(sizes: Sizes) -> int:
    from spcp.figures.tables import comparison_settings

    return int(comparison_settings(sizes.quick, sizes.epochs)["spcp-ann"]["epochs"])


# --------------------------------------------------------------------------- stages
def _booth(ctx: Context) -> dict:
    from spcp.booth import write_group

    root = ctx.fresh("captures")
    captures = {}
    for g in GROUPS:
        dirs = write_group(g, root / g, seed=ctx.seed, points=ctx.sizes.points.get(g),
                           only=ctx.sizes.only.get(g))
        captures[g] = [Path(d).name for d in dirs]
    return {"captures": captures}


def _datasets(ctx: Context) -> dict:
    from spcp.capture import load_capture
    from spcp.dataset import build_dataset, write_dataset
    from spcp.palette import load_palette

    root = ctx.fresh("datasets")
    palette = load_palette()
    caps = {g: [load_capture(d, palette) for d in _capture_dirs(ctx, g)] for g in GROUPS}
    info = {}
    # One dataset per group (Sec. 2.4; the lure's trains Figs. 14-15's model), and one over
    # everything for the optimization's model (Figs. 16-18): its second case sprays blue, which
    # the lure protocol never does, and the paper aims at one model for the whole line
    # (Sec. 3.2).
    for name, group_caps in [*caps.items(), ("all", [c for g in GROUPS for c in caps[g]])]:
        # The group datasets calibrate (Sec. 2.3 step b: the simulated coverage fitted to the
        # changed region). The optimization simulates with the nominal gun, so its model's
        # dataset does not.
        calibrate = name != "all"
        df, norm = build_dataset(group_caps, seed=ctx.seed, calibrate=calibrate, palette=palette)
        write_dataset(root / f"{name}.parquet", df, norm, palette)
        info[name] = {"rows": int(len(df)), "captures": len(group_caps),
                      "thickness_max_um": norm.thickness_max_um}
        if calibrate:
            info[name]["calibration_iou_min"] = float(min(
                c["calibration"]["iou_after"] for c in df.attrs["spcp"]["captures"].values()))
    return info


def _comparison(group: str) -> Callable[[Context], dict]:
    def run(ctx: Context) -> dict:
        from spcp.figures.tables import run_comparison

        folder = ctx.fresh(f"comparison/{group}")
        res = run_comparison(group, folder, dataset_path=ctx.out / "datasets" / f"{group}.parquet",
                             quick=ctx.sizes.quick, seed=ctx.seed, epochs=ctx.sizes.epochs,
                             capture_dirs=_capture_dirs(ctx, group))
        return {"ranking": res["ranking"], "metrics": res["metrics"],
                "noise_floor": res["noise_floor"],
                "seconds": {k: m["seconds"] for k, m in res["models"].items()}}
    return run


def _tables(ctx: Context) -> dict:
    from spcp.figures.tables import LABELS, load_comparison, write_combined

    folder = ctx.fresh("tables")
    results = {g: load_comparison(ctx.out / "comparison" / g) for g in ("A", "B")}
    write_combined(results, folder)
    m = {g: results[g]["metrics"] for g in results}
    ann = {g: m[g]["spcp-ann"] for g in m}
    best = {g: LABELS[results[g]["ranking"][0]] for g in results}
    nets = ", ".join(f"{g}: {results[g]['models']['spcp-ann']['n_parameters']:,}" for g in m)
    entries = [
        {"label": "Table 3", "table": "tables/table3.md", "csv": "tables/table3.csv",
         "title": "Training consumption of the three networks",
         "sentence": f"Optimizer, learning rate and parameter count of the three networks "
                     f"(SPCP-ANN has {nets} parameters; the paper's has about 155k)."},
        {"label": "Fig. 13", "image": "tables/fig13.png",
         "title": "Validation RMSE during training, groups A and B",
         "sentence": "Validation RMSE (Eq. 24) per epoch of the multi-hidden-layer MLP, the "
                     "PSO-tuned single-hidden-layer MLP and SPCP-ANN on each group."},
        {"label": "Table 4", "table": "tables/table4.md", "csv": "tables/table4.csv",
         "title": "Test-set RMSE and MRE of the three networks",
         "sentence": "Test RMSE / MRE of the networks; SPCP-ANN: "
                     + "; ".join(f"{g} {ann[g]['rmse']:.4f} / {ann[g]['mre']:.2f} %" for g in ann)
                     + " (paper: A 0.0288 / 7.743 %, B 0.0177 / 6.814 %)."},
        {"label": "Table 6", "table": "tables/table6.md", "csv": "tables/table6.csv",
         "title": "Test-set RMSE and MRE of LR, AdaBoost, SVR, RF and SPCP-ANN",
         "sentence": "SPCP-ANN against the classical regressors; lowest test RMSE here: "
                     + ", ".join(f"{g} {best[g]}" for g in best) + "."},
    ]
    return {"entries": entries}


def _spcp_ann(dataset: str, rel: str) -> Callable[[Context], dict]:
    """A stage training SPCP-ANN on ``datasets/<dataset>.parquet`` into ``out/<rel>``."""
    def run(ctx: Context) -> dict:
        from spcp.dataset import read_dataset
        from spcp.evaluation import evaluate_model
        from spcp.train import train_model

        folder = ctx.fresh(rel)
        df, norm, palette = read_dataset(ctx.out / "datasets" / f"{dataset}.parquet")
        # All captures together are ~3x group A's rows: cap the rows seen rather than the
        # epochs, so that such a stage costs about what one group's SPCP-ANN does.
        n_train = max(1, int((df["split"] == "train").sum()))
        epochs = int(np.clip(round(MODEL_ROWS / n_train), 1, _network_epochs(ctx.sizes)))
        model, history = train_model("spcp-ann", df, norm, palette, epochs=epochs,
                                     seed=ctx.seed)
        model.save(folder)
        return {"test": evaluate_model(model, df, "test"), "epochs": len(history["val_rmse"]),
                "seconds": history.get("seconds")}
    return run


def _fig11(ctx: Context) -> dict:
    import matplotlib.pyplot as plt
    from spcp.dataset import read_dataset
    from spcp.figures import cross_section, render

    folder = ctx.fresh("figures/fig11")
    fig, info = cross_section.fig11(
        ctx.out / "captures" / "A" / FIG11_ID, ctx.out / "comparison" / "A" / "models" / "spcp-ann",
        read_dataset(ctx.out / "datasets" / "A.parquet"),
        pair_ids=cross_section.pair_ids(ctx.out / "captures" / "A", FIG11_ID))
    render.save(fig, folder / "fig11.png")
    plt.close(fig)
    info["entries"] = [{
        "label": "Fig. 11", "image": "figures/fig11/fig11.png", "svg": "figures/fig11/fig11.svg",
        "title": "Cross-section of a spray spot: actual, SPCP-ANN and linear-in-thickness RGB",
        "sentence": f"Across capture {FIG11_ID} ({info['paint']} on {info['base']}) the RMSE "
                    f"of SPCP-ANN's color against the actual one is {info['rmse_model']:.4f}, "
                    f"that of a per-channel line in simulated thickness "
                    f"{info['rmse_linear']:.4f}; the dashed true thickness shows where the "
                    f"simulated one puts the gradient off."}]
    return info


def _fig12(ctx: Context) -> dict:
    import matplotlib.pyplot as plt
    from spcp.dataset import read_dataset
    from spcp.figures import predicted_vs_actual, render

    folder = ctx.fresh("figures/fig12")
    df = read_dataset(ctx.out / "datasets" / "A.parquet")[0]
    ids = [i for i in FIG12_IDS if i in ctx.infos["booth"]["captures"]["A"]]
    fig, info = predicted_vs_actual.fig12([ctx.out / "captures" / "A" / i for i in ids],
                                          ctx.out / "comparison" / "A" / "models" / "spcp-ann",
                                          dataset_attrs=df.attrs["spcp"])
    render.save(fig, folder / "fig12.png")
    plt.close(fig)
    rows = "; ".join(f"{r['paint']} on {r['base']} {r['de2000']:.2f}" for r in info["rows"])
    info["entries"] = [{
        "label": "Fig. 12", "image": "figures/fig12/fig12.png", "svg": "figures/fig12/fig12.svg",
        "title": "Base, predicted and actual painted surfaces, with the error map",
        "sentence": f"Base, SPCP-ANN-predicted and actual surfaces of group A captures "
                    f"{', '.join(ids)}, rendered on one grid; mean CIEDE2000 over the painted "
                    f"points: {rows}."}]
    return info


def _fig14_15(ctx: Context) -> dict:
    import matplotlib.pyplot as plt
    from spcp.dataset import read_dataset
    from spcp.figures import lure, render

    folder = ctx.fresh("figures/lure")
    attrs = read_dataset(ctx.out / "datasets" / "lure.parquet")[0].attrs["spcp"]
    cap = _capture_dirs(ctx, "lure")[0]
    model = ctx.out / "models" / "lure"
    fig, i14 = lure.fig14(cap, model, dataset_attrs=attrs, trained_on="the lure dataset")
    render.save(fig, folder / "fig14.png")
    plt.close(fig)
    fig, i15 = lure.fig15(cap, model, dataset_attrs=attrs)
    render.save(fig, folder / "fig15.png")
    plt.close(fig)
    entries = [
        {"label": "Fig. 14", "image": "figures/lure/fig14.png", "svg": "figures/lure/fig14.svg",
         "title": "Collecting data and training the model on the lure bait",
         "sentence": f"The lure before and after the green raster, its spraying simulation "
                     f"({i14['painted_points']} of {i14['points']} points painted, up to "
                     f"{i14['thickness_max_um']:.0f} um), both 3D reconstructions and the "
                     f"model's training curve."},
        {"label": "Fig. 15", "image": "figures/lure/fig15.png", "svg": "figures/lure/fig15.svg",
         "title": "Predicted vs. real painted color on the lure bait",
         "sentence": f"SPCP-ANN's predicted lure colors beside the captured ones: RMSE "
                     f"{i15['rmse']:.4f}, MRE {i15['mre']:.2f} %, mean CIEDE2000 "
                     f"{i15['de2000']:.2f} over the painted points."},
    ]
    return {"fig14": i14, "fig15": i15, "entries": entries}


def _optimize(ctx: Context) -> dict:
    from spcp import progress
    from spcp.optimize import run_lure_case

    folder = ctx.fresh("optimize")
    res = run_lure_case(folder, model_dir=ctx.out / "models" / "spcp-ann",
                        quick=ctx.sizes.quick, seed=ctx.seed, show_progress=progress.enabled(),
                        **ctx.sizes.optimize)
    cases = res["cases"]

    def case_sentence(name: str) -> str:
        c = cases[name]
        return (f"f1 (RMSE to the sample) {c['initial']['f1']:.4f} -> {c['chosen']['f1']:.4f}, "
                f"spraying time {c['initial']['f2']:.1f} -> {c['chosen']['f2']:.1f} s, painted "
                f"region IoU with the sample {c.get('iou_initial', float('nan')):.2f} -> "
                f"{c.get('iou_chosen', float('nan')):.2f}")

    entries = [{"label": "Fig. 16", "image": "optimize/fig16_pareto.png",
                "title": "Pareto fronts found by NSGA-II (Eq. 26)",
                "sentence": "Predicted-color error f1 against spraying time f2 of the final "
                            "NSGA-II populations of both lure cases."}]
    for k, name in enumerate(sorted(cases)):
        entries.append({"label": f"Fig. {17 + k}",
                        "image": f"optimize/fig{17 + k}_before_after.png",
                        "title": f"Optimization case {k + 1}: before and after",
                        "sentence": f"Lure {name} ({' then '.join(cases[name]['paints'])}): "
                                    f"{case_sentence(name)}."})
    return {"cases": {n: {k: cases[n].get(k) for k in ("initial", "chosen", "iou_initial",
                                                       "iou_chosen", "wall_s")}
                      for n in cases}, "entries": entries}


def _has_optimization() -> bool:
    try:
        from spcp.optimize import run_lure_case  # noqa: F401
    except ImportError:
        return False
    return True


def stages() -> list[Stage]:
    """The reproduce chain, in order."""
    out = [
        Stage("booth", "booth captures of groups A, B and the lure (Tables 1-2, Fig. 14)",
              ("captures",), (), _booth),
        Stage("datasets", "Eq. 7-13 datasets per group and over all captures",
              ("datasets/A.parquet", "datasets/B.parquet", "datasets/lure.parquet",
               "datasets/all.parquet"), ("booth",), _datasets),
        Stage("compare-A", "seven models on group A", ("comparison/A/comparison.json",),
              ("booth", "datasets"), _comparison("A")),
        Stage("compare-B", "seven models on group B", ("comparison/B/comparison.json",),
              ("booth", "datasets"), _comparison("B")),
        Stage("tables", "Tables 3, 4, 6 and Fig. 13", ("tables/table4.md",),
              ("compare-A", "compare-B"), _tables),
        Stage("model-lure", "SPCP-ANN on the lure dataset (Figs. 14-15)",
              ("models/lure/model.json",), ("datasets",), _spcp_ann("lure", "models/lure")),
        Stage("model", "SPCP-ANN on every capture (the optimization, Figs. 16-18)",
              ("models/spcp-ann/model.json",), ("datasets",), _spcp_ann("all", "models/spcp-ann")),
        Stage("fig11", "Fig. 11 cross-section", ("figures/fig11/fig11.png",),
              ("booth", "datasets", "compare-A"), _fig11),
        Stage("fig12", "Fig. 12 predicted vs actual", ("figures/fig12/fig12.png",),
              ("booth", "datasets", "compare-A"), _fig12),
        Stage("fig14-15", "Figs. 14-15 lure bait", ("figures/lure/fig15.png",),
              ("booth", "datasets", "model-lure"), _fig14_15),
    ]
    if _has_optimization():
        out.append(Stage("optimize", "Figs. 16-18 trajectory optimization on the lure",
                         ("optimize/fig16_pareto.png",), ("model",), _optimize))
    return out


def select(chain: list[Stage], names: list[str] | tuple[str, ...] | None) -> list[Stage]:
    """The named stages and every stage they depend on, in chain order (None: all)."""
    if names is None:
        return list(chain)
    by_name = {st.name: st for st in chain}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise InputError("stages", f"unknown stage(s) {', '.join(unknown)} "
                                   f"(known: {', '.join(by_name)})")
    wanted, todo = set(), list(names)
    while todo:
        n = todo.pop()
        if n not in wanted:
            wanted.add(n)
            todo += by_name[n].deps
    return [st for st in chain if st.name in wanted]


def reproduce(out: str | os.PathLike, *, quick: bool = False, force: bool = False,
              seed: int = 0, sizes: Sizes | str | None = None,
              only: list[str] | tuple[str, ...] | None = None,
              log: Callable[[str], None] | None = None) -> list[StageReport]:
    """Generate the captures, train every model, write every table and figure and the index.

    Args:
        out: output folder (new, empty, or an earlier run to resume).
        quick: the reduced sizes (:data:`SIZES` ``"quick"``) instead of the full ones.
        force: redo every stage.
        seed: seed of every random step (booth, splits, weights, NSGA-II).
        sizes: a :class:`Sizes` or a key of :data:`SIZES`, overriding ``quick``.
        only: run just these stages and what they depend on (the notebooks prepare their
            inputs this way); None: every stage.
        log: called with one line per stage.
    Returns:
        One :class:`StageReport` per stage; ``out/index.html`` and ``out/README.md`` list the
        outputs.
    """
    if sizes is None:
        sizes = SIZES["quick" if quick else "full"]
    elif isinstance(sizes, str):
        if sizes not in SIZES:
            raise InputError("sizes", f"unknown sizes {sizes!r} (use {', '.join(SIZES)})")
        sizes = SIZES[sizes]
    t0 = time.perf_counter()
    reports = run_stages(out, select(stages(), only), sizes=sizes, seed=seed, force=force,
                         log=log)
    write_index(out, reports, sizes=sizes, seed=seed, wall_s=time.perf_counter() - t0)
    return reports


# --------------------------------------------------------------------------- index
def _entries(reports: list[StageReport]) -> list[dict]:
    found = [e for r in reports for e in r.info.get("entries", [])]
    rank = {label: i for i, label in enumerate(PAPER_ORDER)}
    return sorted(found, key=lambda e: rank.get(e["label"], len(rank)))


def _html(text: str) -> str:
    """Escaped text with Markdown's `code` spans as <code>."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


def _header(reports: list[StageReport], sizes: Sizes, seed: int, wall_s: float) -> list[str]:
    ran = [r.name for r in reports if r.status == "ran"]
    return [f"Generated by `spcp reproduce` ({sizes.name} sizes, seed {seed}) with spcp "
            f"{_version()}: this run took {wall_s:.1f} s, running "
            f"{', '.join(ran) if ran else 'no stage'} and reusing the rest.",
            "All data come from the virtual booth (`spcp.booth`), not from the paper's rig; "
            "the paper's own numbers appear beside ours where it prints them."]


def write_index(out: str | os.PathLike, reports: list[StageReport], *, sizes: Sizes, seed: int,
                wall_s: float) -> tuple[Path, Path]:
    """``out/README.md`` and ``out/index.html``: every table and figure in the paper's order,
    one sentence each, and how long each stage took.

    Returns:
        The two paths written.
    """
    import pandas as pd

    out = Path(out)
    entries = _entries(reports)
    head = _header(reports, sizes, seed, wall_s)
    md = ["# The paper's tables and figures, regenerated", "", *head, "",
          "| stage | this run | built in (s) | finished |", "|---|---|---|---|"]
    md += [f"| {r.name} | {r.status} | {r.built_s:.1f} | {r.finished} |" for r in reports]
    body = [f"<h1>The paper's tables and figures, regenerated</h1>",
            *(f"<p>{_html(h)}</p>" for h in head),
            "<table><tr><th>stage</th><th>this run</th><th>built in (s)</th><th>finished</th>"
            "</tr>",
            *(f"<tr><td>{r.name}</td><td>{r.status}</td><td>{r.built_s:.1f}</td>"
              f"<td>{r.finished}</td></tr>" for r in reports), "</table>"]
    for e in entries:
        md += ["", f"## {e['label']}: {e['title']}", "", e["sentence"], ""]
        body += [f"<h2>{_html(e['label'])}: {_html(e['title'])}</h2>",
                 f"<p>{_html(e['sentence'])}</p>"]
        if "image" in e:
            extra = f" ([SVG]({e['svg']}))" if e.get("svg") else ""
            md.append(f"![{e['label']}]({e['image']}){extra}")
            body.append(f'<p><a href="{e["image"]}"><img src="{e["image"]}" '
                        f'alt="{html.escape(e["label"])}" style="max-width:100%"></a></p>')
        if "table" in e:
            md += [(out / e["table"]).read_text(encoding="utf-8").rstrip(), "",
                   f"([CSV]({e['csv']}))"]
            frame = pd.read_csv(out / e["csv"])
            body.append(frame.to_html(index=False, na_rep="", float_format=lambda v: f"{v:.4g}",
                                      border=0))
            body.append(f'<p><a href="{e["csv"]}">CSV</a></p>')
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<title>SPCP reproduce</title><style>body{font-family:sans-serif;max-width:75em;"
            "margin:auto;padding:1em}table{border-collapse:collapse}td,th{padding:2px 8px;"
            "border-bottom:1px solid #ccc;text-align:left}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")
    write_text(out / "README.md", "\n".join(md) + "\n")
    write_text(out / "index.html", page)
    return out / "README.md", out / "index.html"
