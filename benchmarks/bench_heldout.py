"""Held-out captures whose true spray profile the simulation does not share: SPCP-ANN vs floor.

Writes booth group A with a seed the project never developed on (11) and a true gun that is
neither the booth's default (three Gaussians) nor in the family the profile calibration fits
(an elliptical beta cone, :class:`spcp.physics.guns.EllipticBetaGun`): a single tapered Gaussian
on another footprint, :data:`HELD_OUT` (chosen before any result was seen, not tuned after).
Builds the dataset with ``calibrate="coverage"`` and ``calibrate="profile"``, trains the
comparison's full settings (:func:`spcp.experiments.settings.comparison_settings`) of each
model kind on each seed (seed s draws the split and seeds the training, as the comparison's
runs do) and reports test RMSE, mean and min-max over the seeds, against the booth's noise
floor on the same rows. The control is the same models given the booth's TRUE thickness
(coverage rows): the booth's truth is read here for scoring and that control only.

    .venv/bin/python benchmarks/bench_heldout.py [--points 2000] [--seeds 0,1,2]
        [--kinds spcp-ann,rf] [--epochs 40] [--modes coverage,profile,true]
        [--pattern {gaussian,foreign,foreign2..6,default}] [--split {test,val}]

Goal (issue 11): SPCP-ANN within 1.2x the noise floor on these captures.

Protocol of issue 20's last gap (the film on a foreign spray), written before its first number:
FOREIGN's (booth seed 12) test rows had been scored twice, so a new calibration design is
chosen on validation rows only (``--split val``: FOREIGN's validation rows and the
development booth's group A, ``--pattern default`` at booth seed 0), never on test rows; a
candidate that wins there is scored once on FOREIGN2's (booth seed 13) test rows, fixed in a
commit before any capture of it, beside the default ``profile``; three seeds (0, 1, 2) for
every figure, mean and min-max.
The runs of that protocol (README, docs/models.md), in this order::

    bench_heldout.py --pattern foreign --points 3000 --split val --kinds spcp-ann \
        --modes profile,profile-radial
    bench_heldout.py --pattern default --points 3000 --split val --point-split \
        --kinds spcp-ann --modes profile,profile-radial
    bench_heldout.py --pattern foreign2 --points 3000 --kinds spcp-ann \
        --modes profile,profile-radial                        # the judge, once
    bench_heldout.py --pattern foreign --points 3000 --kinds spcp-ann --modes profile-radial
    bench_heldout.py --pattern foreign2 --points 3000 --split val --kinds spcp-ann \
        --modes profile,profile-radial                        # afterwards, a check

The next round (FOREIGN2 seen on both splits): a design is chosen on the validation rows of
FOREIGN, FOREIGN2 and the development group A only, and scored once on FOREIGN3's (booth
seed 14) test rows, fixed in a commit before any capture of it, beside the default.
Its candidates, written down before their first number: SPCP-ANN's film input
(``--thickness-input``: Eq. 11's min-max, the paper's, against ``log:1`` and ``log:0.1``,
the log-scaled film at 1 um and 0.1 um), on the default ``profile`` calibration; the winner
is the lowest mean validation ratio to the noise floor over the three datasets, seeds 0-2,
and it must not be worse than min-max on the development group A beyond its seeds' spread::

    bench_heldout.py --pattern foreign --points 3000 --split val --kinds spcp-ann \
        --modes profile --thickness-input {minmax,log:1,log:0.1}
    bench_heldout.py --pattern foreign2 --points 3000 --split val --kinds spcp-ann \
        --modes profile --thickness-input {minmax,log:1,log:0.1}
    bench_heldout.py --pattern default --points 3000 --split val --point-split \
        --kinds spcp-ann --modes profile --thickness-input {minmax,log:1,log:0.1}
    bench_heldout.py --pattern foreign3 --points 3000 --kinds spcp-ann --modes profile \
        --thickness-input {minmax,WINNER}                     # the judge, once

Validation ratios measured (seeds 0-2, mean): FOREIGN 1.222 / 1.184 / 1.183, FOREIGN2 1.586 /
1.189 / 1.184, group A 1.161 / 1.117 / 1.117 (minmax / log:1 / log:0.1); means 1.323 / 1.163 /
1.161, so the winner is ``log:0.1`` (log:1 within 0.002 of it, inside the seeds' spread), and
it is better than min-max on group A on every seed. Chosen before FOREIGN3 was scored.
FOREIGN3's test rows, scored once after that: min-max 1.68x (1.46-1.81x), ``log:0.1`` 1.22x
(1.19-1.24x): short of 1.2x on the mean (seed 0 meets it).

The round after (FOREIGN3 seen on its test rows), written down before its first number: the
calibration under the chosen input, ``profile`` against ``profile-radial`` (both with
``--thickness-input log:0.1``), chosen on the validation rows of FOREIGN, FOREIGN2, FOREIGN3
and group A by the same rule (lowest mean ratio over the four, seeds 0-2; not worse than
``profile`` on group A beyond its seeds' spread), and scored once on FOREIGN4's (booth seed
15) test rows, fixed in the commit that wrote this paragraph, before any capture of it::

    bench_heldout.py --pattern {foreign,foreign2,foreign3} --points 3000 --split val \
        --kinds spcp-ann --modes profile,profile-radial --thickness-input log:0.1
    bench_heldout.py --pattern default --points 3000 --split val --point-split \
        --kinds spcp-ann --modes profile,profile-radial --thickness-input log:0.1
    bench_heldout.py --pattern foreign4 --points 3000 --kinds spcp-ann \
        --modes profile,profile-radial --thickness-input log:0.1   # the judge, once

Validation ratios measured (``profile`` / ``profile-radial``, seeds 0-2, mean): FOREIGN 1.183
/ 1.202, FOREIGN2 1.184 / 1.264, FOREIGN3 1.205 / 1.448, group A 1.117 / 1.137: ``profile``
stays. FOREIGN4's test rows, scored once: ``profile`` 1.203x (1.167-1.252x),
``profile-radial`` 1.218x (1.21-1.23x); min-max under ``profile`` 1.36x.

A third round, written down before its first number: ``profile`` against ``profile-gauss``
(the beta cone times a Gaussian factor, which lost under min-max on FOREIGN's test rows),
both under ``log:0.1``, on the validation rows of FOREIGN, FOREIGN2, FOREIGN3 and group A,
by the same rule, and scored once on FOREIGN5's (booth seed 16) test rows, fixed in the
commit that wrote this paragraph, before any capture of it::

    bench_heldout.py --pattern {foreign,foreign2,foreign3} --points 3000 --split val \
        --kinds spcp-ann --modes profile,profile-gauss --thickness-input log:0.1
    bench_heldout.py --pattern default --points 3000 --split val --point-split \
        --kinds spcp-ann --modes profile,profile-gauss --thickness-input log:0.1
    bench_heldout.py --pattern foreign5 --points 3000 --kinds spcp-ann \
        --modes profile,profile-gauss --thickness-input log:0.1    # the judge, once

Validation ratios measured (``profile`` / ``profile-gauss``, seeds 0-2, mean): FOREIGN 1.183
/ 1.177, FOREIGN2 1.184 / 1.202, FOREIGN3 1.205 / 1.249, group A 1.117 / 1.115; means 1.172
/ 1.186: ``profile`` stays. FOREIGN5's test rows, scored once: ``profile`` 1.19x
(1.17-1.22x), ``profile-gauss`` 1.22x (1.20-1.23x); min-max under ``profile`` 1.29x
(1.24-1.34x).

Round 4, written on 2026-12-20 before its first number: what is left is the calibrated film's
thin rim (under 0.6 um its true / simulated ratio scatters by 0.42 in the log on FOREIGN3,
and about half of that scatter is per capture: the std of the captures' rim medians is
0.13-0.31 against 0.27-0.31 within a capture on FOREIGN, FOREIGN2 and FOREIGN3, a
diagnostic on the calibrated film against the booth's film, no model scored). The candidate
is ``profile-size``: ``profile`` with each capture's footprint scaled by a factor of its own
(within +-15 %, their geometric mean pinned per gun, as the flows are), so that each
spraying's rim can sit where its colors put it; both under ``log:0.1``. It is chosen on the
validation rows of FOREIGN, FOREIGN2, FOREIGN3, FOREIGN4, FOREIGN5 and group A by the same
rule (the lowest mean ratio over the six, seeds 0-2; not worse than ``profile`` on group A
beyond its seeds' spread), and scored once on FOREIGN6's (booth seed 17) test rows, fixed
in the commit that wrote this paragraph, before any capture of it or any code of the
candidate::

    bench_heldout.py --pattern {foreign,foreign2,foreign3,foreign4,foreign5} --points 3000 \
        --split val --kinds spcp-ann --modes profile,profile-size --thickness-input log:0.1
    bench_heldout.py --pattern default --points 3000 --split val --point-split \
        --kinds spcp-ann --modes profile,profile-size --thickness-input log:0.1
    bench_heldout.py --pattern foreign6 --points 3000 --kinds spcp-ann \
        --modes profile,profile-size --thickness-input log:0.1    # the judge, once

Validation ratios measured (``profile`` / ``profile-size``, seeds 0-2, mean and min-max):
FOREIGN 1.183 (1.161-1.195) / 1.131 (1.102-1.148), FOREIGN2 1.184 (1.178-1.188) / 1.129
(1.105-1.145), FOREIGN3 1.205 (1.197-1.221) / 1.184 (1.139-1.215), FOREIGN4 1.158
(1.142-1.174) / 1.122 (1.118-1.130), FOREIGN5 1.193 (1.169-1.223) / 1.114 (1.105-1.122),
group A 1.118 (1.106-1.128) / 1.124 (1.113-1.130); means over the six 1.174 / 1.134.
``profile-size`` is lower on the mean and on every foreign spray's mean (on 13 of the 15
foreign seed runs; FOREIGN3's seeds 0 and 1 the other way, 1.215 / 1.197 and 1.198 / 1.197), and on group A it is
0.006 higher (on each seed), inside ``profile``'s spread there (0.022): ``profile-size`` is chosen, before
FOREIGN6 was written or scored. FOREIGN6's test rows, scored once: ``profile-size`` 1.11x
(1.07-1.16x; 1.070 / 1.158 / 1.108), ``profile`` 1.24x (1.22-1.27x); ``profile-size`` with
the min-max input 1.21x (1.15-1.29x). Afterwards, as checks (their test rows seen before):
``profile-size`` / ``profile`` on the test rows of FOREIGN 1.130 / 1.186, FOREIGN2 1.126 /
1.221, FOREIGN3 1.196 / 1.216, FOREIGN4 1.120 / 1.203, FOREIGN5 1.128 / 1.192.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from bench_profile import _ratio_spread  # benchmarks/ is the script's folder: on sys.path

from spcp.booth.deposition import HELD_OUT_PATTERN, SprayPattern

#: The held-out true gun (spcp.booth.deposition.HELD_OUT_PATTERN), fixed before measuring.
HELD_OUT = HELD_OUT_PATTERN
#: A second foreign spray (issue 20), fixed on 2026-12-19 before any capture of it was made or
#: any number measured, and before any change to the calibration was tried on it: a narrow
#: core with a wide, thin skirt (not a beta shape: the radial profile falls fast, then
#: lingers), on an ellipse of edge tangents 0.27 x 0.22 rolled 70 deg, a shorter transfer
#: loss, 5 % flow errors; for judging a more flexible radial profile on a spray it was not
#: designed on. Its booth seed is 12.
FOREIGN = SprayPattern(weights=(0.8, 0.2), sigmas=(0.22, 0.75), tan_major=0.27,
                       tan_minor=0.22, roll_deg=70.0, loss_length_m=0.3, flow_sigma=0.05)
#: The judge of issue 20's last gap (a third foreign spray), fixed on 2026-12-20 in a commit
#: made before any capture of it existed, any number was measured on it, or the calibration
#: candidates it judges (``profile-radial``) were written: a flat-topped core with a steep
#: shoulder and a faint wide halo (a difference of Gaussians plus a wide one, so the profile
#: stays near 1 to rho ~ 0.3, falls to half by rho ~ 0.5, and keeps about 1 % out to rho
#: ~ 0.8: neither a beta shape nor FOREIGN's narrow core with a skirt), on an ellipse of
#: edge tangents 0.25 x 0.23 rolled -15 deg, a transfer loss length of 0.5 m, 3.5 % flow
#: errors. FOREIGN's test rows were scored twice before it existed; designs are chosen on
#: validation rows (FOREIGN's, the development group's) and scored once on FOREIGN2's test
#: rows. Its booth seed is 13.
FOREIGN2 = SprayPattern(weights=(2.5, -1.6, 0.1), sigmas=(0.40, 0.31, 1.5), tan_major=0.25,
                        tan_minor=0.23, roll_deg=-15.0, loss_length_m=0.5, flow_sigma=0.035)
#: The judge of the next design for that gap (a fourth foreign spray), fixed on 2026-12-20 in a
#: commit made before any capture of it existed or any number was measured on it, and before
#: the candidates it judges were measured anywhere: a fan-shaped footprint (edge tangents
#: 0.30 x 0.19, an aspect of 1.6, rolled 40 deg), a flat top with a slight rise off the axis
#: and a broad shoulder (the profile stays above 0.95 to rho ~ 0.2, is half at rho ~ 0.5 and
#: about 10 % at rho ~ 0.75), a transfer loss length of 0.35 m, 4.5 % flow errors, 1.5 deg
#: spray-axis errors. FOREIGN2's test and validation rows have both been scored, so the next
#: design is chosen on validation rows (FOREIGN's, FOREIGN2's, the development group's) and
#: scored once on FOREIGN3's test rows. Its booth seed is 14.
FOREIGN3 = SprayPattern(weights=(1.3, -0.6, 0.3), sigmas=(0.45, 0.25, 0.9), tan_major=0.30,
                        tan_minor=0.19, roll_deg=40.0, loss_length_m=0.35, flow_sigma=0.045,
                        tilt_sigma_deg=1.5)
#: The judge of the round after (a fifth foreign spray), fixed on 2026-12-20 in a commit made
#: before any capture of it existed or any number was measured on it: a needle core over a
#: broad cone (a narrow Gaussian on the axis over a wide one: the profile falls to 0.6 by rho
#: ~ 0.2, then nearly linearly to 0.1 at rho ~ 0.7), on an ellipse of edge tangents 0.28 x
#: 0.24 rolled -60 deg, a transfer loss length of 0.45 m, 5 % flow errors and 1.5 mm nozzle
#: position errors. Its booth seed is 15.
FOREIGN4 = SprayPattern(weights=(0.35, 0.65), sigmas=(0.10, 0.60), tan_major=0.28,
                        tan_minor=0.24, roll_deg=-60.0, loss_length_m=0.45, flow_sigma=0.05,
                        position_sigma_m=1.5e-3)
#: The judge of the third round (a sixth foreign spray), fixed on 2026-12-20 in a commit made
#: before any capture of it existed or any number was measured on it: a broad, rounded
#: profile (two wide Gaussians: above 0.9 to rho ~ 0.15, half at rho ~ 0.43, 5 % at rho
#: ~ 0.75) on a nearly round footprint (edge tangents 0.26 x 0.255 rolled 10 deg), a
#: transfer loss length of 0.6 m, 4 % flow errors. Its booth seed is 16.
FOREIGN5 = SprayPattern(weights=(0.7, 0.3), sigmas=(0.35, 0.80), tan_major=0.26,
                        tan_minor=0.255, roll_deg=10.0, loss_length_m=0.6, flow_sigma=0.04)
#: The judge of the fourth round (a seventh foreign spray), fixed on 2026-12-20 in a commit
#: made before any capture of it existed, any number was measured on it, or the candidate it
#: judges was written: a peaked profile with a halo (three Gaussians: 0.87 at rho 0.15, half
#: at rho ~ 0.37, 10 % at rho ~ 0.65), on an ellipse of edge tangents 0.29 x 0.22 rolled
#: -35 deg, a transfer loss length of 0.5 m, 4.5 % flow errors, 1.2 deg spray-axis and
#: 1.2 mm nozzle position errors. Its booth seed is 17.
FOREIGN6 = SprayPattern(weights=(0.55, 0.35, 0.10), sigmas=(0.28, 0.55, 1.1), tan_major=0.29,
                        tan_minor=0.22, roll_deg=-35.0, loss_length_m=0.5, flow_sigma=0.045,
                        tilt_sigma_deg=1.2, position_sigma_m=1.2e-3)
#: The project's own booth gun (``--pattern default`` at booth seed 0: the development group
#: A, for choosing a design on its validation rows).
PATTERNS = {"gaussian": HELD_OUT, "foreign": FOREIGN, "foreign2": FOREIGN2,
            "foreign3": FOREIGN3, "foreign4": FOREIGN4,
            "foreign5": FOREIGN5, "foreign6": FOREIGN6, "default": SprayPattern()}
#: Booth seed of the held-out captures (the project's captures use 0), per pattern.
BOOTH_SEED = 11
BOOTH_SEEDS = {"gaussian": BOOTH_SEED, "foreign": 12, "foreign2": 13, "foreign3": 14,
               "foreign4": 15, "foreign5": 16, "foreign6": 17, "default": 0}
MODES = ("coverage", "profile", "profile-gauss", "profile-radial", "profile-size")
#: modes built only when asked for (--modes)
OPTIONAL_MODES = ("profile-gauss", "profile-radial", "profile-size")


def _captures(caps_dir: Path, points: int | None, booth_seed: int,
              pattern: SprayPattern = HELD_OUT) -> list[Path]:
    from spcp.booth import write_group

    if not caps_dir.exists():
        write_group("A", caps_dir, seed=booth_seed, points=points, pattern=pattern)
    dirs = sorted((p for p in caps_dir.iterdir() if (p / "capture.json").is_file()),
                  key=lambda p: p.name)
    with np.load(dirs[0] / "truth.npz", allow_pickle=False) as z:   # reused: the same gun?
        made_with = json.loads(z["spray_pattern"].reshape(-1)[0])
    if made_with != json.loads(json.dumps(asdict(pattern))):
        raise SystemExit(f"{caps_dir}: captures made with another gun; remove the folder")
    return dirs


def _dataset(out: Path, mode: str, caps, palette, seed: int):
    from spcp.ingest.dataset import build_dataset, read_dataset, write_dataset

    path = out / f"dataset-{mode}.parquet"
    if path.exists():   # reused: the timing is the one recorded when it was built
        df, norm, _ = read_dataset(path)
        return df, norm, float(df.attrs["spcp"].get("bench_seconds", float("nan")))
    t0 = time.perf_counter()
    df, norm = build_dataset(caps, seed=seed, calibrate=mode, palette=palette)
    seconds = time.perf_counter() - t0
    df.attrs["spcp"]["bench_seconds"] = seconds
    write_dataset(path, df, norm, palette)
    return df, norm, seconds


def _keys(df) -> list[tuple]:
    """Each row's post point: (capture, x, y, z), the same in every dataset of a capture."""
    return list(zip(df["capture"], df["x"].round(9), df["y"].round(9), df["z"].round(9)))


def _spread(values: list[float]) -> dict:
    return {"mean": float(np.mean(values)), "min": float(min(values)),
            "max": float(max(values)), "values": [float(v) for v in values]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=None, help="points per capture "
                    "(default: the booth's full size)")
    ap.add_argument("--pattern", choices=sorted(PATTERNS), default="gaussian",
                    help="the held-out true gun (default gaussian: HELD_OUT; foreign: "
                         "FOREIGN; foreign2..5: FOREIGN2..5; default: the booth's own gun, booth "
                         "seed 0, the development group A)")
    ap.add_argument("--booth-seed", type=int, default=None,
                    help="booth seed (default: the pattern's, 11, 12-16 or 0)")
    ap.add_argument("--split", choices=("test", "val"), default="test",
                    help="rows scored: test (default) or val (the networks' best-epoch "
                         "validation rows: for choosing a design without looking at test rows)")
    ap.add_argument("--seeds", default="0,1,2", help="split and training seeds")
    ap.add_argument("--kinds", default="spcp-ann,rf", help="comma-separated model kinds")
    ap.add_argument("--epochs", type=int, default=None, help="network epochs "
                    "(default: the comparison's full setting)")
    ap.add_argument("--modes", default="coverage,profile,true",
                    help="thickness sources to train on: coverage, profile, profile-gauss, "
                         "profile-radial (calibrations; profile-gauss: the beta cone times a "
                         "Gaussian factor; profile-radial: a measured piecewise-linear "
                         "radial profile), "
                         "true (the control: the booth's true thickness, coverage rows)")
    ap.add_argument("--point-split", action="store_true",
                    help="draw seed s's split over the post points of all trained modes' "
                         "datasets together (a point has one label in every dataset) and also "
                         "score every model on the split's rows that all those datasets have "
                         "(calibrations whose footprints differ keep different rows: a wider "
                         "one adds rows of bare base, easy to predict)")
    ap.add_argument("--thickness-input", default="minmax",
                    help="the networks' film input: minmax (Eq. 11, the default) or log:S, "
                         "ln(1 + t / S) / ln(1 + t_max / S) at the scale S um "
                         "(spcp.models.networks.THICKNESS_INPUTS)")
    ap.add_argument("--out", default="/tmp/bench_heldout", help="work folder")
    a = ap.parse_args(argv)

    from spcp._plumbing.progress import pbar
    from spcp.booth.truth import noise_floor, with_true_thickness
    from spcp.experiments.settings import comparison_settings
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import split_labels
    from spcp.ingest.palette import load_palette
    from spcp.ingest.record import DatasetRecord
    from spcp.models.evaluation import evaluate_model
    from spcp.models.train import train_model

    seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
    wanted = [m for m in a.modes.split(",") if m]
    if not wanted or set(wanted) - {*MODES, "true"}:
        ap.error(f"--modes: use {', '.join(MODES)}, true (got {a.modes!r})")
    kinds = [k for k in a.kinds.split(",") if k]
    from spcp.models.networks import INPUT_KINDS, parse_thickness_input

    try:
        inputs = parse_thickness_input(a.thickness_input) \
            if a.thickness_input != "minmax" else {}
    except ValueError as e:
        ap.error(f"--thickness-input: {e}")
    pattern = PATTERNS[a.pattern]
    if a.booth_seed is None:
        a.booth_seed = BOOTH_SEEDS[a.pattern]
    tag = "" if a.pattern == "gaussian" else f"-{a.pattern}"
    out = Path(a.out) / f"A-{a.points or 'full'}-b{a.booth_seed}{tag}"
    t0 = time.perf_counter()
    dirs = _captures(out / "captures", a.points, a.booth_seed, pattern)
    booth_s = time.perf_counter() - t0
    palette = load_palette()
    caps = [load_capture(d, palette) for d in dirs]
    settings = comparison_settings(False, a.epochs)
    result: dict = {"pattern": asdict(pattern), "booth_seed": a.booth_seed,
                    "points": a.points or "full", "captures": len(caps), "seeds": seeds,
                    "kinds": kinds, "epochs": settings["spcp-ann"]["epochs"],
                    "thickness_input": a.thickness_input,
                    "split": a.split,
                    "booth_s": booth_s, "modes": {}}
    frames = {}
    built = [m for m in MODES if m not in OPTIONAL_MODES or m in wanted]
    for mode in built:
        df, norm, seconds = _dataset(out, mode, caps, palette, seeds[0])
        frames[mode] = (df, norm)
        cals = DatasetRecord.of(df.attrs["spcp"]).calibrations()
        res: dict = {"rows": len(df), "dataset_s_per_capture": seconds / len(caps),
                     "iou_before": float(np.mean([c["iou_before"] for c in cals])),
                     "iou_after": float(np.mean([c["iou_after"] for c in cals])),
                     "ratio": _ratio_spread(df, dirs)}
        if mode.startswith("profile"):
            res["residual_before"] = float(np.mean([c["residual_before"] for c in cals]))
            res["residual_after"] = float(np.mean([c["residual_after"] for c in cals]))
            res["pooled_gun"] = cals[0]["pooled_gun"]
        result["modes"][mode] = res
    if "true" in wanted:
        frames["true t"] = with_true_thickness(frames["coverage"][0], dirs)
        result["modes"]["true t"] = {"rows": len(frames["true t"][0])}
    trained = [m for m in frames if (m if m in MODES else "true") in wanted]

    keys = {m: _keys(frames[m][0]) for m in trained}
    union = sorted(set().union(*keys.values())) if a.point_split else []
    shared = set.intersection(*(set(k) for k in keys.values())) if a.point_split else set()
    jobs = [(m, s) for m in trained for s in seeds]
    for mode, s in pbar(jobs, total=len(jobs), desc="held-out runs"):
        df, norm = frames[mode]
        rows = df.copy()
        if a.point_split:                          # one label per point, in every dataset
            label = dict(zip(union, split_labels(len(union), s)))
            rows["split"] = [label[k] for k in keys[mode]]
        else:
            rows["split"] = split_labels(len(df), s)   # seed s's split (seeds[0]: the dataset's)
        floor = noise_floor(rows, dirs, a.split)
        res = result["modes"][mode]
        res.setdefault("floor", []).append(floor["rmse"])
        for kind in kinds:
            t1 = time.perf_counter()
            hp = {**settings[kind], **(inputs if kind in INPUT_KINDS else {})}
            model, _ = train_model(kind, rows, norm, palette, seed=s, **hp)
            m = evaluate_model(model, rows, a.split)
            run = res.setdefault("models", {}).setdefault(kind, {"runs": []})
            run["runs"].append({"seed": s, "rmse": m["rmse"], "floor": floor["rmse"],
                                "x_floor": m["rmse"] / floor["rmse"], "n": m["n"],
                                "train_s": time.perf_counter() - t1})
            if a.point_split:
                both = rows[np.array([k in shared for k in keys[mode]])]
                ms, fs = evaluate_model(model, both, a.split), noise_floor(both, dirs, a.split)
                run["runs"][-1].update({"shared_rmse": ms["rmse"], "shared_floor": fs["rmse"],
                                        "shared_x_floor": ms["rmse"] / fs["rmse"],
                                        "shared_n": ms["n"]})
                print(f"  {mode} {kind} seed {s}, the {ms['n']} {a.split} rows every dataset "
                      f"has: RMSE {ms['rmse']:.4f}, floor {fs['rmse']:.4f}, "
                      f"{ms['rmse'] / fs['rmse']:.3f}x", flush=True)
            print(f"  {mode} {kind} seed {s}, {a.split} rows: RMSE {m['rmse']:.4f}, floor {floor['rmse']:.4f}, "
                  f"{m['rmse'] / floor['rmse']:.3f}x", flush=True)
    for res in result["modes"].values():
        for run in res.get("models", {}).values():
            run["rmse"] = _spread([r["rmse"] for r in run["runs"]])
            run["x_floor"] = _spread([r["x_floor"] for r in run["runs"]])
            if a.point_split:
                run["shared_x_floor"] = _spread([r["shared_x_floor"] for r in run["runs"]])
                run["shared_rmse"] = _spread([r["shared_rmse"] for r in run["runs"]])

    print(f"held-out group A: {len(caps)} captures, points {a.points or 'full'}, booth seed "
          f"{a.booth_seed}, true gun {a.pattern}: Gaussians {pattern.weights} sigma "
          f"{pattern.sigmas}, tan {pattern.tan_major}/{pattern.tan_minor}, roll "
          f"{pattern.roll_deg:g} deg; "
          f"seeds {seeds}, {result['epochs']} network epochs, thickness input "
          f"{a.thickness_input}, scored on the {a.split} rows")
    for mode in built:
        r = result["modes"][mode]
        q = r["ratio"]
        extra = (f", color residual {r['residual_before']:.4f} -> {r['residual_after']:.4f}"
                 if mode.startswith("profile") else "")
        print(f"  {mode}: {r['rows']} rows, {r['dataset_s_per_capture']:.2f} s/capture, IoU "
              f"{r['iou_before']:.3f} -> {r['iou_after']:.3f}, true/sim thickness p5/p50/p95 "
              f"{q['p5']:.2f}/{q['median']:.2f}/{q['p95']:.2f} (std ln {q['std_log']:.3f})"
              f"{extra}")
    print(f"{'thickness':<10}{'model':<10}{'floor':>8}{'RMSE mean':>11}{'min-max':>16}"
          f"{'x floor mean':>14}{'min-max':>13}   x floor per seed")
    for mode, r in result["modes"].items():
        for kind, run in r.get("models", {}).items():
            rm, xf = run["rmse"], run["x_floor"]
            print(f"{mode:<10}{kind:<10}{np.mean(r['floor']):>8.4f}{rm['mean']:>11.4f}"
                  f"{rm['min']:>8.4f}-{rm['max']:.4f}{xf['mean']:>13.2f}x"
                  f"{xf['min']:>7.2f}-{xf['max']:.2f}x   "
                  + " ".join(f"{v:.3f}" for v in xf["values"]))
            if a.point_split:
                sx = run["shared_x_floor"]
                print(f"{'':<10}{'':<10}{'shared rows':>8}{run['shared_rmse']['mean']:>11.4f}"
                      f"{'':>16}{sx['mean']:>13.2f}x{sx['min']:>7.2f}-{sx['max']:.2f}x   "
                      + " ".join(f"{v:.3f}" for v in sx["values"]))
    name = ("bench_heldout" + ("" if a.split == "test" else f"-{a.split}")
            + ("-point-split" if a.point_split else "")
            + ("" if a.thickness_input == "minmax"
               else "-" + a.thickness_input.replace(":", "")) + ".json")
    result["point_split"] = a.point_split
    (out / name).write_text(json.dumps(result, indent=1, default=float))
    done = {m: r["models"] for m, r in result["modes"].items() if r.get("models")}
    print(json.dumps({"bench": "heldout", "points": a.points or "full", "seeds": seeds,
                      "pattern": a.pattern, "split": a.split,
                      "x_floor": {m: {k: [round(v, 3) for v in run["x_floor"]["values"]]
                                      for k, run in models.items()}
                                  for m, models in done.items()},
                      "rmse": {m: {k: [round(v, 5) for v in run["rmse"]["values"]]
                                   for k, run in models.items()}
                               for m, models in done.items()}}))
    print(f"wrote {out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
