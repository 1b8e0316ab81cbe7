"""Spread over seeds: mean, standard deviation and range of a metric, and a ranking that is
stated only where the spread separates two models.

With a handful of seeds a difference of a few percent between two models is often smaller
than what another split or another initialization changes. :func:`ranks_above` says one model
is better than another only when their ranges over the seeds do not overlap (the worst run of
the one is better than the best run of the other); :func:`ranking_sentence` turns that into
the sentence the tables, the README and notebook 05 quote.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np


def summarize(values: Sequence[float]) -> dict[str, float | int | list[float]]:
    """Mean, sample standard deviation (ddof = 1; 0 for one value), min, max of per-seed values.

    Args:
        values: one metric per seed (e.g. test RMSE of each run).
    Returns:
        ``{"mean", "std", "min", "max", "n", "values"}``.
    Raises:
        ValueError: no values, or a value that is not finite.
    """
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"need finite per-seed values, got {v.tolist()}")
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size),
            "values": [float(x) for x in v]}


def ranks_above(a: Mapping, b: Mapping) -> bool:
    """Whether model ``a`` (lower is better, e.g. RMSE) ranks above ``b`` given their spreads.

    Only when both have at least two seeds and ``a``'s worst seed is better than ``b``'s best
    (``a["max"] < b["min"]``): the ranges do not overlap.

    Args:
        a, b: :func:`summarize` results.
    """
    return bool(min(a["n"], b["n"]) >= 2 and a["max"] < b["min"])


def ranking_sentence(spreads: Mapping[str, Mapping], labels: Mapping[str, str] | None = None,
                     *, metric: str = "test RMSE", digits: int = 4) -> str:
    """What the seeds let one say about the order of the models.

    Args:
        spreads: per model, a :func:`summarize` result of one metric (lower is better).
        labels: display names per model (default: the keys).
        metric: the metric's name in the sentence.
        digits: decimals of the numbers.
    Returns:
        One paragraph: every model's mean +- std (min-max) in order of the mean, the models
        whose ranges overlap the best one's (not separated from it), for each model the ones
        it ranks above by :func:`ranks_above`, and the other pairs the spread leaves unordered.
    """
    labels = labels or {}
    name = {k: labels.get(k, k) for k in spreads}
    order = sorted(spreads, key=lambda k: spreads[k]["mean"])
    if not order:
        return "No models."
    n = min(int(spreads[k]["n"]) for k in order)
    f = f"{{:.{digits}f}}"
    parts = [f"{name[k]} {f.format(spreads[k]['mean'])} ± {f.format(spreads[k]['std'])} "
             f"({f.format(spreads[k]['min'])}-{f.format(spreads[k]['max'])})" for k in order]
    out = [f"{metric}, mean ± std (min-max) over {n} seed{'s' if n != 1 else ''}: "
           + "; ".join(parts) + "."]
    if n < 2:
        out.append("One seed gives no spread, so no ranking is stated.")
        return " ".join(out)
    best = order[0]
    tied = [k for k in order[1:] if not ranks_above(spreads[best], spreads[k])]
    if tied:
        out.append(f"The seeds do not separate {name[best]} from "
                   f"{_join([name[k] for k in tied])} (their ranges overlap), so no order "
                   f"among {'them' if len(tied) > 1 else 'the two'} is stated.")
    else:
        out.append(f"{name[best]} ranks first: its worst seed beats every other model's "
                   f"best.")
    claims = []
    for k in order:
        below = [j for j in order if j != k and ranks_above(spreads[k], spreads[j])]
        if below and (k != best or tied):
            claims.append(f"{name[k]} ranks above {_join([name[j] for j in below])}")
    if claims:
        out.append("Separated by the spread (worst seed better than the other's best): "
                   + "; ".join(claims) + ".")
    # the pairs below the best that no claim orders: say so, rather than let the list imply it
    loose = [f"{name[a]} and {name[b]}" for i, a in enumerate(order) for b in order[i + 1:]
             if a != best and not ranks_above(spreads[a], spreads[b])]
    if loose:
        out.append("Not separated (ranges overlap): " + "; ".join(loose) + ".")
    elif len(order) > 1 and not claims and tied:
        out.append("No pair of models is separated by the spread.")
    return " ".join(out)


def _join(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
