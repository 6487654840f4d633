"""What every skeletonization method shares: scikit-learn's parameter convention.

A method's `__init__` only stores its named parameters (`get_params`, `set_params` and
`sklearn.base.clone` come from `BaseEstimator`); `check_params` rejects values outside
their range before any work; `run(points) -> Skeleton` does the work and records
`recorded_params()` in the skeleton it returns.
"""

from __future__ import annotations

import inspect
from typing import ClassVar

from sklearn.base import BaseEstimator

from vinedata.errors import VineError


class Skeletonizer(BaseEstimator):
    """A skeletonization method: parameters in `__init__`, the work in `run(points) -> Skeleton`."""

    method: ClassVar[str]  # the name every skeleton it makes records
    positive: ClassVar[tuple[str, ...]] = ()  # parameters that must be > 0

    def check_params(self) -> None:
        """Raise VineError on the first parameter outside its range."""
        for name in self.positive:
            value = getattr(self, name)
            try:
                ok = float(value) > 0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise VineError(f"{name} must be a positive number, got {value!r}")

    def recorded_params(self) -> dict:
        """{"method": name, parameter: value, ...} in `__init__` order: what a skeleton records."""
        names = [n for n in inspect.signature(type(self).__init__).parameters if n != "self"]
        return {"method": self.method, **{n: getattr(self, n) for n in names}}
