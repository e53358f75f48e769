"""Numbers across seeds: mean +- std (as the paper reports) and the interquartile mean with a
bootstrap 95% confidence interval (Agarwal et al. 2021, "Deep RL at the edge of the statistical
precipice": the IQM is robust to one outlying seed and, unlike the median, uses half the data).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
"""Fixed, so the same runs always give the same interval."""


@dataclass(frozen=True)
class Stats:
    """One metric over seeds. ``std`` is the sample standard deviation (ddof 1; 0 for one seed)."""

    mean: float
    std: float
    iqm: float
    ci_low: float
    ci_high: float
    n: int

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    def mean_std(self, digits: int = 3) -> str:
        if math.isnan(self.mean):
            return "n/a"
        return f"{self.mean:.{digits}f} ± {self.std:.{digits}f}"

    def iqm_ci(self, digits: int = 3) -> str:
        if math.isnan(self.iqm):
            return "n/a"
        return f"{self.iqm:.{digits}f} [{self.ci_low:.{digits}f}, {self.ci_high:.{digits}f}]"


def iqm(values: np.ndarray) -> float:
    """Mean of the middle 50% (``scipy.stats.trim_mean`` cutting 25% from each end)."""
    return float(stats.trim_mean(values, 0.25))


def summarize(values: list[float] | np.ndarray) -> Stats:
    """Mean, std, IQM and the IQM's percentile-bootstrap 95% CI of the finite ``values``."""
    data = np.asarray(values, dtype=float)
    data = data[np.isfinite(data)]
    n = int(data.size)
    if n == 0:
        return Stats(math.nan, math.nan, math.nan, math.nan, math.nan, 0)
    mean = float(data.mean())
    std = float(data.std(ddof=1)) if n > 1 else 0.0
    center = iqm(data)
    if n == 1 or np.all(data == data[0]):
        return Stats(mean, std, center, center, center, n)
    result = stats.bootstrap(
        (data,),
        lambda x, axis: stats.trim_mean(x, 0.25, axis=axis),
        n_resamples=BOOTSTRAP_RESAMPLES,
        confidence_level=0.95,
        method="percentile",
        rng=np.random.default_rng(BOOTSTRAP_SEED),
    )
    low, high = result.confidence_interval
    return Stats(mean, std, center, float(low), float(high), n)


def probability_of_improvement(x: list[float], y: list[float]) -> dict[str, float]:
    """P(X > Y): the chance that a run of X scores above a run of Y, over every pair of their
    finite values (ties count one half; Agarwal et al. 2021), with a percentile-bootstrap 95%
    CI over the runs of each (resampled apart: the seeds are not paired; NaN with one run on a
    side). NaN without data."""
    a = np.asarray(x, dtype=float)
    b = np.asarray(y, dtype=float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0:
        return {"p": math.nan, "ci_low": math.nan, "ci_high": math.nan,
                "n_x": int(a.size), "n_y": int(b.size)}  # fmt: skip

    def p_better(u: np.ndarray, v: np.ndarray, axis: int = -1) -> np.ndarray:
        diff = np.expand_dims(u, -1) - np.expand_dims(v, -2)  # every pair, resample by resample
        return np.mean((diff > 0) + 0.5 * (diff == 0), axis=(-2, -1))

    p = float(p_better(a, b))
    if np.all(np.concatenate([a, b]) == a[0]):
        low = high = p  # every value the same: so is every resample
    elif a.size < 2 or b.size < 2:
        low = high = math.nan  # no interval from one run on a side
    else:
        result = stats.bootstrap(
            (a, b),
            p_better,
            n_resamples=BOOTSTRAP_RESAMPLES,
            confidence_level=0.95,
            method="percentile",
            rng=np.random.default_rng(BOOTSTRAP_SEED),
        )
        low, high = (float(v) for v in result.confidence_interval)
    return {"p": p, "ci_low": low, "ci_high": high, "n_x": int(a.size), "n_y": int(b.size)}


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` points (fewer at the start), NaNs skipped."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    x = np.asarray(values, dtype=float)
    finite = np.isfinite(x)
    sums = np.cumsum(np.where(finite, x, 0.0))
    counts = np.cumsum(finite)
    sums[window:] = sums[window:] - sums[:-window]
    counts[window:] = counts[window:] - counts[:-window]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def band(
    curves: list[tuple[np.ndarray, np.ndarray]], points: int = 200
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Curves of several seeds on one grid: ``(x, mean, low, high)`` with low/high = mean -+ std.

    The grid spans the steps every curve covers (up to the shortest run), each curve linearly
    interpolated onto it; one curve gives a band of zero width.
    """
    usable = [(x, y) for x, y in curves if x.size and np.isfinite(y).any()]
    if not usable:
        empty = np.zeros(0)
        return empty, empty, empty, empty
    start = max(float(x[0]) for x, _ in usable)
    stop = min(float(x[-1]) for x, _ in usable)
    if stop <= start:
        grid = np.asarray([stop])
    else:
        grid = np.linspace(start, stop, min(points, max(len(x) for x, _ in usable)))
    stacked = np.stack([np.interp(grid, x[np.isfinite(y)], y[np.isfinite(y)]) for x, y in usable])
    mean = stacked.mean(axis=0)
    std = stacked.std(axis=0, ddof=1) if len(usable) > 1 else np.zeros_like(mean)
    return grid, mean, mean - std, mean + std
