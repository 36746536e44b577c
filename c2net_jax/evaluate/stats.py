"""Statistics for corrected-vs-uncorrected comparisons: Welch and paired t-tests, Cohen's d, CIs."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from scipy import stats as sps


def t_interval(mean: float, std: float, n: int, confidence: float = 0.95) -> tuple[float, float]:
  """The Student-t confidence interval of a mean from its sample's mean, standard deviation (ddof 1)
  and size (`scipy.stats.t.interval`): NaN under two samples, where there is no spread to scale it
  (tables show it as n/a); (mean, mean) where the samples are all equal."""
  if n < 2:
    return (float("nan"), float("nan"))
  if std == 0:
    return (float(mean), float(mean))
  lo, hi = sps.t.interval(confidence, n - 1, loc=mean, scale=std / np.sqrt(n))
  return (float(lo), float(hi))


def mean_ci(x: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
  """Student-t confidence interval of the mean of `x` (`t_interval`; NaN under two values)."""
  x = np.asarray(x, np.float64)
  if x.size < 2:
    return (float("nan"), float("nan"))
  return t_interval(x.mean(), x.std(ddof=1), x.size, confidence)


def versus_target(mean: float, ci: Sequence[float] | None, target: float) -> tuple[str, bool]:
  """Where an estimate lies against `target`: "above" where its 95 % CI's low end is at or above it,
  "below" where the high end is under it, else "spans" (without a CI, the mean alone decides); and
  whether the mean reaches `target`."""
  reaches = bool(mean >= target)
  if ci is None:
    return ("above" if reaches else "below"), reaches
  lo, hi = ci
  return ("above" if lo >= target else "below" if hi < target else "spans"), reaches


def cohens_d(a: np.ndarray, b: np.ndarray) -> float:
  """(mean(b) - mean(a)) / pooled standard deviation."""
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  pooled = np.sqrt(
    ((a.size - 1) * a.var(ddof=1) + (b.size - 1) * b.var(ddof=1)) / max(a.size + b.size - 2, 1)
  )
  return float((b.mean() - a.mean()) / pooled) if pooled > 0 else 0.0


def compare(baseline: np.ndarray, treated: np.ndarray, confidence: float = 0.95) -> dict[str, Any]:
  """Compares per-episode values of two arms run on the same initial states (paired by index).

  Reports both Welch's t-test (the paper's unpaired view) and the paired t-test (the design here:
  both arms share initial states and noise), Cohen's d, and a CI of the mean difference.

  Exactly constant paired differences take the paired t-test's limits: a nonzero one is decisive
  (paired t = +-inf, p = 0), a zero one (the arms agree on every episode) gives t = 0, p = 1.
  """
  a, b = np.asarray(baseline, np.float64), np.asarray(treated, np.float64)
  if a.shape != b.shape or a.ndim != 1 or a.size < 2:
    raise ValueError("compare needs two 1-D arrays of equal length >= 2")
  diff = b - a
  constant = not np.any(diff != diff[0])
  with np.errstate(all="ignore"):
    welch = sps.ttest_ind(b, a, equal_var=False)
    paired = None if constant else sps.ttest_rel(b, a)
  lo, hi = mean_ci(diff, confidence)
  base_mean = a.mean()
  return {
    "n": int(a.size),
    "baseline_mean": float(base_mean),
    "baseline_std": float(a.std(ddof=1)),
    "treated_mean": float(b.mean()),
    "treated_std": float(b.std(ddof=1)),
    "baseline_ci": mean_ci(a, confidence),
    "treated_ci": mean_ci(b, confidence),
    "diff_mean": float(diff.mean()),
    "diff_ci": (lo, hi),
    "pct_change": float(100.0 * diff.mean() / abs(base_mean)) if base_mean != 0 else float("nan"),
    "variance_change_pct": float(100.0 * (b.var(ddof=1) / a.var(ddof=1) - 1.0))
    if a.var(ddof=1) > 0
    else float("nan"),
    "welch_t": float(welch.statistic),
    "welch_p": float(welch.pvalue),
    "paired_t": float(paired.statistic) if paired is not None else _limit_t(diff[0]),
    "paired_p": float(paired.pvalue) if paired is not None else float(diff[0] == 0),
    "cohens_d": cohens_d(a, b),
    "confidence": confidence,
  }


def _limit_t(d: float) -> float:
  """The paired t of differences all equal to `d`: +-inf, or 0 where they are all 0."""
  return float(np.copysign(np.inf, d)) if d != 0 else 0.0
