"""The machine-learning baselines of Sec. 4.4 (Table 5 settings), stored without pickle.

scikit-learn fits them; the fitted numbers are then exported as plain arrays (linear
coefficients; each tree's children / feature / threshold / value arrays; SVR support vectors,
dual coefficients and intercepts) and prediction runs in numpy from those arrays, so a saved
model loads without executing code. The tests check the numpy prediction against
scikit-learn's own ``predict``.

- ``lr``: ordinary least squares, multi-output.
- ``adaboost``: AdaBoost.R2 (``AdaBoostRegressor``) of depth-3 regression trees (scikit-learn's
  default base tree), 50 estimators, learning rate 1, one ensemble per color channel
  (``MultiOutputRegressor``); prediction is the weighted median of the trees.
- ``rf``: random forest, 100 trees of depth <= 8, squared error, natively multi-output.
- ``svr``: RBF support vector regression, C = 1, gamma = 0.2, epsilon 0.03 (scikit-learn's
  0.1 is meant for targets of unit scale; the colors are in [0, 1] with a spread of about
  0.3, and 0.03 had the lowest validation RMSE of 0.1, 0.03, 0.01 on group A, though only by
  1.5 %: docs/models.md), one per channel. Its fit is quadratic in the number of rows, so it trains on a seeded random
  subsample of ``max_train`` rows (5000 by default) when the training set is larger.
"""
from __future__ import annotations

import os
import time

import numpy as np

from spcp.models.base import ColorModel, expect, register
from spcp.models.metrics import rmse

CHUNK = 16384


def _n_jobs() -> int:
    n = os.environ.get("OMP_NUM_THREADS", "")
    return int(n) if n.isdigit() and int(n) > 0 else (os.cpu_count() or 1)


def _val_rmse(model: ColorModel, X_val, Y_val) -> float:

    return rmse(model.predict(X_val), Y_val)


class SklearnColorModel(ColorModel):
    """Shared fit bookkeeping for the scikit-learn kinds."""

    def fit(self, X_train, Y_train, X_val, Y_val, *, epochs=None, seed=0) -> dict:
        X = np.asarray(X_train, np.float32)
        Y = np.asarray(Y_train, np.float64)
        max_train = self.hp.get("max_train")
        note = ""
        if max_train is not None and len(X) > int(max_train):
            rng = np.random.default_rng(seed)
            take = np.sort(rng.choice(len(X), size=int(max_train), replace=False))
            X, Y = X[take], Y[take]
            note = f"trained on a random subsample of {len(X)} of {len(X_train)} rows"
        t0 = time.perf_counter()
        self._fit(X, Y, seed)
        seconds = time.perf_counter() - t0
        self.fitted = True
        v = _val_rmse(self, X_val, Y_val)
        self.history = {"val_rmse": [v], "best_val_rmse": v, "best_epoch": 1, "epochs_run": 1,
                        "seconds": seconds, "samples_per_s": len(X) / max(seconds, 1e-9),
                        "n_train": int(len(X)), "seed": int(seed), "note": note,
                        "interrupted": False}
        return self.history

    def _fit(self, X: np.ndarray, Y: np.ndarray, seed: int) -> None:
        raise NotImplementedError


@register
class LinearModel(SklearnColorModel):
    """Linear regression (Table 6, LR)."""

    name = "lr"
    DEFAULTS = {}

    def _fit(self, X, Y, seed):
        from sklearn.linear_model import LinearRegression

        m = LinearRegression().fit(X.astype(np.float64), Y)
        self.coef, self.intercept = m.coef_.astype(np.float64), m.intercept_.astype(np.float64)
        self.sk = m

    def _predict(self, X):
        return X.astype(np.float64) @ self.coef.T + self.intercept

    def _to_arrays(self):
        return {"coef": self.coef, "intercept": self.intercept}

    def load_arrays(self, a):
        self.coef = expect(a, "coef", (3, self.n_features), np.float64)
        self.intercept = expect(a, "intercept", (3,), np.float64)


# -- trees ---------------------------------------------------------------------------------
def pack_trees(trees) -> dict[str, np.ndarray]:
    """Fitted sklearn trees -> padded (T, M) arrays (M = the largest node count)."""
    T = len(trees)
    M = max(t.tree_.node_count for t in trees)
    O = trees[0].tree_.value.shape[1]
    left = np.full((T, M), -1, np.int32)
    right = np.full((T, M), -1, np.int32)
    feature = np.zeros((T, M), np.int32)
    threshold = np.zeros((T, M), np.float64)
    value = np.zeros((T, M, O), np.float64)
    for i, est in enumerate(trees):
        tr = est.tree_
        n = tr.node_count
        left[i, :n], right[i, :n] = tr.children_left, tr.children_right
        feature[i, :n] = np.maximum(tr.feature, 0)  # leaves carry -2; never read
        threshold[i, :n] = tr.threshold
        value[i, :n] = tr.value[:, :, 0]
    return {"left": left, "right": right, "feature": feature, "threshold": threshold,
            "value": value}


def check_trees(a: dict[str, np.ndarray], prefix: str, n_features: int, n_out: int) -> dict:
    """Validate packed tree arrays so traversal stays in bounds and terminates."""
    left = expect(a, prefix + "left", (None, None), np.int64)
    T, M = left.shape
    right = expect(a, prefix + "right", (T, M), np.int64)
    feature = expect(a, prefix + "feature", (T, M), np.int64)
    threshold = expect(a, prefix + "threshold", (T, M), np.float64)
    value = expect(a, prefix + "value", (T, M, n_out), np.float64)
    own = np.arange(M)[None, :]
    leaf = left == -1
    if T == 0 or M == 0:
        raise ValueError("no trees")
    if not np.array_equal(leaf, right == -1):
        raise ValueError("tree node with one child")
    # sklearn numbers children after their parent: this also rules out cycles
    if np.any(~leaf & ((left <= own) | (right <= own) | (left >= M) | (right >= M))):
        raise ValueError("tree child index out of order or range")
    if np.any(~leaf & ((feature < 0) | (feature >= n_features))):
        raise ValueError("tree feature index out of range")
    if not (np.isfinite(value).all() and np.isfinite(threshold[~leaf]).all()):
        raise ValueError("non-finite tree values")
    return {"left": left, "right": right, "feature": feature, "threshold": threshold,
            "value": value}


def tree_leaves(trees: dict[str, np.ndarray], X: np.ndarray) -> np.ndarray:
    """Leaf values of every tree for every row: (T, N, O). Loops over depth, not points."""
    left, right, feature, threshold = (trees[k] for k in ("left", "right", "feature",
                                                           "threshold"))
    T = left.shape[0]
    out = np.empty((T, X.shape[0], trees["value"].shape[2]))
    rows_t = np.arange(T)[:, None]
    for s in range(0, X.shape[0], CHUNK):
        Xc = X[s:s + CHUNK]
        cols = np.arange(Xc.shape[0])[None, :]
        node = np.zeros((T, Xc.shape[0]), np.int64)
        while True:
            l = left[rows_t, node]
            inner = l != -1
            if not inner.any():
                break
            # same test as sklearn: float32 feature value <= float64 threshold
            go_left = Xc[cols, feature[rows_t, node]] <= threshold[rows_t, node]
            node = np.where(inner, np.where(go_left, l, right[rows_t, node]), node)
        out[:, s:s + CHUNK] = trees["value"][rows_t, node]
    return out


@register
class RandomForest(SklearnColorModel):
    """Random forest regression (Table 5: 100 trees, depth 8, squared error)."""

    name = "rf"
    DEFAULTS = {"n_estimators": 100, "max_depth": 8, "max_train": None}

    def _fit(self, X, Y, seed):
        from sklearn.ensemble import RandomForestRegressor

        m = RandomForestRegressor(n_estimators=int(self.hp["n_estimators"]),
                                  max_depth=int(self.hp["max_depth"]), criterion="squared_error",
                                  random_state=seed, n_jobs=_n_jobs()).fit(X, Y)
        self.trees = pack_trees(m.estimators_)
        self.sk = m

    def _predict(self, X):
        leaves = tree_leaves(self.trees, X)
        acc = np.zeros(leaves.shape[1:])
        for t in range(leaves.shape[0]):  # sklearn's order of accumulation
            acc += leaves[t]
        return acc / leaves.shape[0]

    def _to_arrays(self):
        return dict(self.trees)

    def load_arrays(self, a):
        self.trees = check_trees(a, "", self.n_features, 3)


def weighted_median(pred: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """AdaBoost.R2 prediction: per row, the weighted median over estimators.

    Args:
        pred: (N, T) estimator predictions; weights: (T,) estimator weights.
    """
    # same steps as sklearn's AdaBoostRegressor._get_median_predict
    sorted_idx = np.argsort(pred, axis=1)
    cdf = np.cumsum(weights[sorted_idx], axis=1)
    median_idx = (cdf >= 0.5 * cdf[:, -1][:, None]).argmax(axis=1)
    rows = np.arange(pred.shape[0])
    return pred[rows, sorted_idx[rows, median_idx]]


@register
class AdaBoost(SklearnColorModel):
    """AdaBoost.R2 of regression trees (Table 5: 50 estimators, learning rate 1)."""

    name = "adaboost"
    DEFAULTS = {"n_estimators": 50, "learning_rate": 1.0, "max_depth": 3, "loss": "linear"}

    def _fit(self, X, Y, seed):
        from sklearn.ensemble import AdaBoostRegressor
        from sklearn.multioutput import MultiOutputRegressor
        from sklearn.tree import DecisionTreeRegressor

        base = AdaBoostRegressor(DecisionTreeRegressor(max_depth=int(self.hp["max_depth"])),
                                 n_estimators=int(self.hp["n_estimators"]),
                                 learning_rate=float(self.hp["learning_rate"]),
                                 loss=self.hp["loss"], random_state=seed)
        m = MultiOutputRegressor(base).fit(X, Y)
        self.channels = []
        for est in m.estimators_:
            n = len(est.estimators_)
            self.channels.append({**pack_trees(est.estimators_),
                                  "weights": est.estimator_weights_[:n].astype(np.float64)})
        self.sk = m

    def _predict(self, X):
        cols = []
        for ch in self.channels:
            pred = tree_leaves(ch, X)[:, :, 0].T  # (N, T)
            cols.append(weighted_median(pred, ch["weights"]))
        return np.stack(cols, axis=1)

    def _to_arrays(self):
        return {f"c{i}/{k}": v for i, ch in enumerate(self.channels) for k, v in ch.items()}

    def load_arrays(self, a):
        self.channels = []
        for i in range(3):
            ch = check_trees(a, f"c{i}/", self.n_features, 1)
            ch["weights"] = expect(a, f"c{i}/weights", (ch["left"].shape[0],), np.float64)
            self.channels.append(ch)


@register
class SupportVector(SklearnColorModel):
    """RBF support vector regression (Table 5: C 1.0, gamma 0.2; epsilon 0.03 for [0, 1]
    targets), one per channel."""

    name = "svr"
    DEFAULTS = {"C": 1.0, "gamma": 0.2, "epsilon": 0.03, "max_train": 5000}

    def _fit(self, X, Y, seed):
        from sklearn.multioutput import MultiOutputRegressor
        from sklearn.svm import SVR

        m = MultiOutputRegressor(SVR(kernel="rbf", C=float(self.hp["C"]),
                                     gamma=float(self.hp["gamma"]),
                                     epsilon=float(self.hp["epsilon"]))).fit(X, Y)
        self.channels = [{"support_vectors": e.support_vectors_.astype(np.float64),
                          "dual_coef": e.dual_coef_[0].astype(np.float64),
                          "intercept": e.intercept_.astype(np.float64)} for e in m.estimators_]
        self.sk = m

    def _predict(self, X):
        X = X.astype(np.float64)
        g = float(self.hp["gamma"])
        out = np.empty((X.shape[0], 3))
        xx = (X ** 2).sum(1)
        for i, ch in enumerate(self.channels):
            sv = ch["support_vectors"]
            ss = (sv ** 2).sum(1)
            for s in range(0, X.shape[0], 4096):
                d2 = np.maximum(xx[s:s + 4096, None] + ss[None, :] - 2.0 * X[s:s + 4096] @ sv.T,
                                0.0)
                out[s:s + 4096, i] = np.exp(-g * d2) @ ch["dual_coef"] + ch["intercept"][0]
        return out

    def _to_arrays(self):
        return {f"c{i}/{k}": v for i, ch in enumerate(self.channels) for k, v in ch.items()}

    def load_arrays(self, a):
        self.channels = []
        for i in range(3):
            sv = expect(a, f"c{i}/support_vectors", (None, self.n_features), np.float64)
            self.channels.append({
                "support_vectors": sv,
                "dual_coef": expect(a, f"c{i}/dual_coef", (sv.shape[0],), np.float64),
                "intercept": expect(a, f"c{i}/intercept", (1,), np.float64)})
