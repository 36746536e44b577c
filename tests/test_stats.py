"""Paired statistics (`c2net_jax.evaluate.stats.compare`), including exactly constant paired differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from c2net_jax.evaluate import stats
from c2net_jax.evaluate.sweep import SweepConfig, select_and_report
from envs.spec import EnvSpec

SPEC = EnvSpec(
  name="toy",
  obs_size=1,
  action_size=1,
  dt=1.0,
  state_names=("s",),
  action_names=("a",),
  reward_names=("r",),
  episode_length=10,
)


def test_paired_test_matches_scipy_on_noisy_differences():
  rng = np.random.default_rng(0)
  a = rng.normal(100.0, 10.0, 64)
  b = a + rng.normal(2.0, 1.0, 64)
  r = stats.compare(a, b)
  ref = sps.ttest_rel(b, a)
  assert r["paired_t"] == pytest.approx(ref.statistic) and r["paired_p"] == pytest.approx(
    ref.pvalue
  )
  assert r["diff_ci"][0] < 2.0 < r["diff_ci"][1]


@pytest.mark.parametrize("shift", [3.0, -0.25])
def test_a_constant_nonzero_difference_is_decisive(shift):
  """Every episode gains exactly `shift` (exact in binary, so the differences are exactly equal): no
  noise, a real effect. p = 0 (not 1), t = +-inf; differences equal only up to rounding are scipy's."""
  a = 2.5 * np.arange(16.0)
  r = stats.compare(a, a + shift)
  assert r["paired_p"] == 0.0 and r["paired_t"] == np.copysign(np.inf, shift)
  assert r["diff_mean"] == shift and r["diff_ci"] == (shift, shift)
  rounded = stats.compare(a + 0.1, a + 0.1 + shift)  # not exactly equal differences
  assert 0.0 <= rounded["paired_p"] < 1e-100


def test_a_constant_zero_difference_is_no_evidence():
  """Arms that agree on every episode (an inert correction) give p = 1, t = 0."""
  a = np.linspace(10.0, 50.0, 16)
  r = stats.compare(a, a.copy())
  assert (r["paired_p"], r["paired_t"], r["diff_mean"]) == (1.0, 0.0, 0.0)


def test_selection_chooses_a_noise_free_gain_on_validation():
  """The sweep's rule (best validation arm, paired p < min_validation_gain_p) picks an arm whose
  every validation episode gains the same amount, and keeps lambda = 0 when no arm moves."""
  sweep = SweepConfig(lams=(0.5,), taus=(1.0, 2.0))
  E = 8

  def results(shifts):
    base = np.arange(float(E))
    returns = np.stack([base + s for s in shifts])[:, :, None]
    K = len(shifts)
    return {
      "returns": returns,
      "window_returns": returns,
      "length": np.full((K, E), 10.0),
      "fell": np.zeros((K, E), bool),
      "mean_gain": np.ones((K, E, 1)),
      "mean_abs_raw": np.ones((K, E, 1)),
      "mean_abs_action": np.ones((K, E, 1)),
      "entropy_change": np.zeros((K, E)),
      **{
        k: np.zeros((K, 10))
        for k in ("curve_reward_mean", "curve_reward_std", "curve_alive", "curve_forward")
      },
    }

  class Rollout:
    windows = (10,)

  gain = select_and_report(
    results([0, 0.5, 1.0]), results([0, 0.5, 1.0]), SPEC, sweep, Rollout, None
  )
  assert gain["chosen"]["lam"] == 0.5 and gain["chosen"]["tau"] == 2.0
  assert gain["chosen"]["correction_helps_on_validation"]
  assert gain["grid"][2]["val_paired_p"] == 0.0
  inert = select_and_report(results([0, 0, 0]), results([0, 0, 0]), SPEC, sweep, Rollout, None)
  assert not inert["chosen"]["correction_helps_on_validation"] and inert["chosen"]["lam"] == 0.0
  assert [g["val_paired_p"] for g in inert["grid"][1:]] == [1.0, 1.0]


def test_one_confidence_interval_function():
  """Every CI over samples is `stats.t_interval` (scipy's Student-t interval): the textbook
  mean +- t_0.975 s / sqrt(n) to rounding, none (NaN, shown as n/a) from one sample, zero width
  where every sample is equal."""
  from c2net_jax.evaluate import replication

  x = np.array([1.0, 4.0, 2.5, 3.0, 7.0])
  half = sps.t.ppf(0.975, 4) * x.std(ddof=1) / np.sqrt(5)
  np.testing.assert_allclose(stats.mean_ci(x), (x.mean() - half, x.mean() + half), rtol=1e-12)
  assert all(np.isnan(stats.mean_ci(np.array([3.0]))))
  assert stats.t_interval(2.0, 0.0, 4) == (2.0, 2.0)
  one = replication.across([3.0])
  assert one["mean"] == 3.0 and one["n"] == 1 and replication.ci_text(one["ci"]) == "n/a"
  assert replication.ci_text(["nan", "nan"]) == "n/a"  # as JSON stores it
  assert replication.ci_text(replication.across([1.0, 2.0])["ci"]) == "-4.85, 7.85"


@pytest.mark.parametrize(
  "mean, ci, target, side, reaches",
  [
    (3187.7, [2690.6, 3684.8], 3000.0, "spans", True),
    (2900.0, [2690.6, 3100.0], 3000.0, "spans", False),
    (3000.0, [3000.0, 3100.0], 3000.0, "above", True),  # a CI ending on the target reaches it
    (1300.0, [1198.0, 1402.0], 2000.0, "below", False),
    (2999.0, None, 3000.0, "below", False),  # no CI: the mean alone
    (3000.0, None, 3000.0, "above", True),
  ],
)
def test_versus_target_places_the_ci(mean, ci, target, side, reaches):
  assert stats.versus_target(mean, ci, target) == (side, reaches)
