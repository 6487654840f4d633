"""The pruning-weight model of paper §IV-D and its repeated random splits (§V-B, Table I, Fig. 8).

Five features per vine (`skeleton.vigor.features`), z-scored on the training split only,
then a linear regression. Every model of a comparison is scored on the same `folds` random
70/30 splits (`ShuffleSplit` through `cross_validate`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.linear_model import LinearRegression
from sklearn.model_selection import ShuffleSplit, cross_validate
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from vinedata.errors import VineError


class VigorModel(RegressorMixin, BaseEstimator):
    """Z-score normalisation (fitted on the rows given to `fit` only) + linear regression."""

    def __init__(self, fit_intercept: bool = True):
        self.fit_intercept = fit_intercept

    def fit(self, X, y) -> "VigorModel":
        X, y = _as_2d(X), np.asarray(y, np.float64).ravel()
        self.pipeline_ = Pipeline([("scale", StandardScaler()),
                                   ("linear", LinearRegression(fit_intercept=self.fit_intercept))])
        self.pipeline_.fit(X, y)
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X) -> np.ndarray:
        return self.pipeline_.predict(_as_2d(X))

    @property
    def scaler_(self) -> StandardScaler:
        return self.pipeline_.named_steps["scale"]

    @property
    def coef_(self) -> np.ndarray:
        """Weights on the z-scored features (kg per standard deviation)."""
        return self.pipeline_.named_steps["linear"].coef_

    @property
    def intercept_(self) -> float:
        return float(self.pipeline_.named_steps["linear"].intercept_)


def _as_2d(X) -> np.ndarray:
    X = np.asarray(X, np.float64)
    return X.reshape(-1, 1) if X.ndim == 1 else X


# ---- repeated random splits (Table I: 100 folds of 70/30) -----------------------------------
def splitter(n: int, folds: int = 100, test_size: float = 0.3, seed: int = 0) -> ShuffleSplit:
    """The `folds` random train/test splits of `n` vines, checked; the same for a given seed."""
    if n < 4:
        raise VineError(f"need at least 4 vines with a pruning weight to split (got {n})")
    if folds < 1:
        raise VineError(f"--folds must be at least 1 (got {folds})")
    if not 0 < test_size < 1:
        raise VineError(f"--test-size must lie between 0 and 1 (got {test_size})")
    # ShuffleSplit's test size: ceil(test_size * n); fewer than 2 test vines gives no R²
    n_test = int(np.ceil(test_size * n))
    if n_test < 2:
        raise VineError(f"test split of {n} vines at {test_size:.0%} holds fewer than 2 vines")
    if n_test >= n:
        raise VineError(f"test split of {n} vines at {test_size:.0%} leaves no vine to train on")
    return ShuffleSplit(n_splits=folds, test_size=test_size, random_state=seed)


def split_indices(n: int, folds: int = 100, test_size: float = 0.3,
                  seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (train, test) index pairs of `splitter`'s splits."""
    return list(splitter(n, folds, test_size, seed).split(np.zeros((n, 1))))


@dataclass
class SplitScores:
    """Test R² and RMSE (kg) per split, and each vine's mean prediction while in a test split."""

    r2: np.ndarray
    rmse: np.ndarray
    oof_mean: np.ndarray  # (n,) mean test-split prediction per vine, NaN if never tested
    models: list = field(default_factory=list, repr=False)
    y: np.ndarray | None = field(default=None, repr=False)  # the measured weights

    @property
    def r2_pooled(self) -> float:
        """R² of each vine's mean test prediction over all vines tested at least once.

        It is measured on every vine, not on one split's few, so it stays meaningful where
        the per-split R² of a small test split is noise (NaN without `y`).
        """
        if self.y is None:
            return math.nan
        ok = np.isfinite(self.oof_mean)
        if ok.sum() < 2:
            return math.nan
        y, p = self.y[ok], self.oof_mean[ok]
        tot = float(np.sum((y - y.mean()) ** 2))
        return 1.0 - float(np.sum((y - p) ** 2)) / tot if tot > 0 else math.nan

    def summary(self) -> dict[str, float]:
        return {"r2_mean": float(np.mean(self.r2)), "r2_std": float(np.std(self.r2)),
                "rmse_mean": float(np.mean(self.rmse)), "rmse_std": float(np.std(self.rmse)),
                "r2_pooled": self.r2_pooled}


def evaluate_splits(X: np.ndarray | Mapping[str, np.ndarray], y: np.ndarray, folds: int = 100,
                    test_size: float = 0.3, seed: int = 0, model: BaseEstimator | None = None,
                    keep_models: bool = False) -> SplitScores | dict[str, SplitScores]:
    """Fit on each training split, score on its test split; every model sees the same splits.

    `X` is one feature matrix, or a mapping name -> matrix (then a mapping of scores).
    """
    y = np.asarray(y, np.float64).ravel()
    single = not isinstance(X, Mapping)
    Xs = {k: _as_2d(v) for k, v in ({"_": X} if single else dict(X)).items()}
    for k, v in Xs.items():
        if len(v) != len(y):
            raise VineError(f"model {k}: {len(v)} feature rows for {len(y)} weights")
        if not np.isfinite(v).all():
            raise VineError(f"model {k}: features hold NaN or infinite values")
    if not np.isfinite(y).all():
        raise VineError("pruning weights hold NaN or infinite values")
    # an int random_state makes each split() call draw the same splits, for every model
    cv = splitter(len(y), folds, test_size, seed)
    proto = model if model is not None else VigorModel()
    out = {}
    for name, Xm in Xs.items():
        res = cross_validate(proto, Xm, y, cv=cv, error_score="raise",
                             scoring={"r2": "r2", "rmse": "neg_root_mean_squared_error"},
                             return_estimator=True, return_indices=True)
        pred_sum, pred_n = np.zeros(len(y)), np.zeros(len(y))
        for m, te in zip(res["estimator"], res["indices"]["test"]):
            pred_sum[te] += m.predict(Xm[te])
            pred_n[te] += 1
        with np.errstate(invalid="ignore", divide="ignore"):
            oof = np.where(pred_n > 0, pred_sum / np.maximum(pred_n, 1), np.nan)
        out[name] = SplitScores(res["test_r2"], -res["test_rmse"], oof,
                                list(res["estimator"]) if keep_models else [], y)
    return out["_"] if single else out


def drop_one(X: np.ndarray, y: np.ndarray, names: Sequence[str], folds: int = 100,
             test_size: float = 0.3, seed: int = 0) -> dict[str, SplitScores]:
    """Fig. 8: the model with all features, and with each one left out, on the same splits."""
    X = _as_2d(X)
    if X.shape[1] != len(names):
        raise VineError(f"{X.shape[1]} feature columns for {len(names)} names")
    variants = {"all": X}
    for j, name in enumerate(names):
        variants[f"without {name}"] = np.delete(X, j, axis=1)
    return evaluate_splits(variants, y, folds, test_size, seed)


__all__ = ["SplitScores", "VigorModel", "drop_one", "evaluate_splits", "split_indices",
           "splitter"]
