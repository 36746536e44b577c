"""`DiscoverConfig`: the options of causal discovery (`c2net_jax.discover`)."""

from __future__ import annotations

import dataclasses

TESTS = ("fisherz", "rff")
CONDITIONINGS = ("all", "backward")


@dataclasses.dataclass(frozen=True)
class DiscoverConfig:
  """Options of `discover_graph`.

  Attributes:
    test: "fisherz" (linear, partial correlation) or "rff" (nonlinear, RCIT-style random features).
    alpha: significance level of each CI test; an edge needs p < alpha. It is per test, with no
      multiple-testing correction: of the m true non-edges about alpha * m pass this step, and the
      score threshold removes those whose effect is negligible.
    threshold: minimum influence score (in [0, 1], see the module docstring) of a kept edge.
    conditioning: "all" (fisherz: all other inputs; rff: the screened candidate parents) or
      "backward" (PC-style iterative pruning of the conditioning set, see the module docstring).
    action_squares: fisherz: also test each action's squared deviation from its mean,
      (a_j - mean a_j)^2, as a second feature of a_j (given every other input and feature); the edge
      a_j -> y_i takes the term with the smaller p-value, doubled (Bonferroni over the two terms), and
      that term's score. Finds effects symmetric in an action, such as a quadratic control cost, that
      the linear test misses when the actions centre on zero. rff's features are nonlinear already.
    max_prune_iters: rounds of the backward pruning at most.
    num_features: rff: random Fourier features per variable in the test (plus the variable itself).
    num_condition_features: rff: random Fourier features per conditioning variable (>= num_features;
      the test features are the first `num_features` of them).
    max_condition: rff: at most this many candidate parents per output are conditioned on; screened
      inputs ranked below that are left untested (p = 1, counted in meta["untested_pairs"]).
    screen_alpha: rff: significance level of the screen (marginal rff or fisherz) that picks the
      candidate parents (looser than alpha so weak parents still enter the conditioning set).
    ridge: rff: ridge added to the feature covariance (features have unit scale) before residualising.
    bandwidth_pairs: rff: random row pairs of the median heuristic for each variable's kernel width.
    chunk_size: rff: rows per chunk when accumulating the feature Gram matrix (bounds memory).
    min_samples: fewer rows than max(min_samples, n_inputs + 10) is a ValueError.
    collinear_tol: an input whose residual variance given the earlier kept inputs is below this
      fraction of its variance is excluded as a duplicate / linear combination.
    seed: seed of the random Fourier features and of the bandwidth subsample.
  """

  test: str = "fisherz"
  alpha: float = 0.01
  threshold: float = 0.1
  conditioning: str = "all"
  action_squares: bool = False
  max_prune_iters: int = 20
  num_features: int = 5
  num_condition_features: int = 10
  max_condition: int = 24
  screen_alpha: float = 0.1
  ridge: float = 1e-3
  bandwidth_pairs: int = 5000
  chunk_size: int = 4096
  min_samples: int = 100
  collinear_tol: float = 1e-8
  seed: int = 0

  def __post_init__(self):
    if self.test not in TESTS:
      raise ValueError(f"discover: unknown test {self.test!r}; choose one of {', '.join(TESTS)}")
    if self.conditioning not in CONDITIONINGS:
      raise ValueError(
        f"discover: unknown conditioning {self.conditioning!r}; choose one of {', '.join(CONDITIONINGS)}"
      )
    if not isinstance(self.action_squares, bool):
      raise ValueError(
        f"discover: action_squares must be true or false, got {self.action_squares!r}"
      )
    if self.action_squares and self.test != "fisherz":
      raise ValueError(
        "discover: action_squares applies to the fisherz test (rff's features are nonlinear already)"
      )
    if not 0.0 < self.alpha < 1.0:
      raise ValueError("discover needs 0 < alpha < 1")
    if not 0.0 <= self.threshold < 1.0:
      raise ValueError("discover needs 0 <= threshold < 1 (scores lie in [0, 1])")
    if not self.alpha <= self.screen_alpha < 1.0:
      raise ValueError("discover needs alpha <= screen_alpha < 1")
    if self.num_features < 1 or self.num_condition_features < self.num_features:
      raise ValueError("discover needs 1 <= num_features <= num_condition_features")
    if (
      self.max_condition < 1
      or self.max_prune_iters < 1
      or self.chunk_size < 1
      or self.bandwidth_pairs < 1
    ):
      raise ValueError(
        "discover needs max_condition, max_prune_iters, chunk_size >= 1 and bandwidth_pairs >= 1"
      )
    if self.ridge <= 0 or not 0 < self.collinear_tol < 1 or self.min_samples < 1:
      raise ValueError("discover needs ridge > 0, 0 < collinear_tol < 1 and min_samples >= 1")
