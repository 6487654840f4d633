"""What every skeletonization method shares: scikit-learn's parameter convention.

A method's `__init__` only stores its named parameters; `get_params` and `set_params`
follow scikit-learn's estimator API, so `sklearn.base.clone` and parameter searches work,
without importing scikit-learn (0.7 s of a `vine skeleton run` process: `BaseEstimator`
brings scipy.stats with it); `check_params` rejects values outside their range before any
work; `run(points) -> Skeleton` does the work and records `recorded_params()` in the
skeleton it returns.
"""

from __future__ import annotations

import inspect
from typing import ClassVar

from vinedata.errors import VineError


class Skeletonizer:
    """A skeletonization method: parameters in `__init__`, the work in `run(points) -> Skeleton`."""

    method: ClassVar[str]  # the name every skeleton it makes records
    positive: ClassVar[tuple[str, ...]] = ()  # parameters that must be > 0
    optional: ClassVar[tuple[str, ...]] = ()  # parameters that must be ≥ 0 (0: the step is off)

    @classmethod
    def _param_names(cls) -> list[str]:
        return [n for n in inspect.signature(cls.__init__).parameters if n != "self"]

    def get_params(self, deep: bool = True) -> dict:
        """The parameters, by name, in `__init__` order (scikit-learn's estimator API)."""
        return {n: getattr(self, n) for n in self._param_names()}

    def set_params(self, **params) -> "Skeletonizer":
        """Set parameters by name (unknown names raise ValueError, as scikit-learn's do)."""
        names = set(self._param_names())
        for k, v in params.items():
            if k not in names:
                raise ValueError(f"invalid parameter {k!r} for {type(self).__name__}; "
                                 f"valid parameters are {sorted(names)}")
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        sig = inspect.signature(type(self).__init__).parameters
        changed = [f"{n}={getattr(self, n)!r}" for n in self._param_names()
                   if getattr(self, n) != sig[n].default]
        return f"{type(self).__name__}({', '.join(changed)})"

    def check_params(self) -> None:
        """Raise VineError on the first parameter outside its range."""
        for names, ok, what in ((self.positive, lambda v: v > 0, "a positive number"),
                                (self.optional, lambda v: v >= 0, "0 (off) or a positive number")):
            for name in names:
                value = getattr(self, name)
                try:
                    good = not isinstance(value, bool) and ok(float(value))
                except (TypeError, ValueError):
                    good = False
                if not good:
                    raise VineError(f"{name} must be {what}, got {value!r}")

    def recorded_params(self) -> dict:
        """{"method": name, parameter: value, ...} in `__init__` order: what a skeleton records."""
        return {"method": self.method, **self.get_params()}
