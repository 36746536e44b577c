"""Stage `discover`: which input (s_t, a_t) drives which output (s_t+1, reward components).

Every candidate edge input j -> output i is one conditional-independence (CI) test of
x_j ⟂ y_i | Z_ji. Edges only point from inputs to outputs (time order), so the graph is bipartite and
no orientation step is needed: an edge is kept when the test rejects independence (p < alpha) and
the influence score exceeds `threshold`. All pairs are tested at once in JAX; the data enter once,
through one Gram matrix, and everything after that is small batched linear algebra.

Tests (`DiscoverConfig.test`):

* `fisherz` (linear-Gaussian): Z_ji = all other inputs. One Cholesky solve of the input correlation
  matrix gives every standardised regression coefficient b_ji of y_i on all inputs, and with it
  every partial correlation r_ji = t / sqrt(t^2 + dof) = b_ji / sqrt(b_ji^2 + rss_i * P_jj)
  (P = inverse input correlation, rss_i = 1 - R_i^2); the p-value is causal-learn's Fisher z:
  z = atanh(r), X = sqrt(n - |Z| - 3) |z|, p = 2 (1 - Phi(X)). Runs in float64 so p-values match
  causal-learn's `fisherz` CIT to ~1e-12.
* `rff` (nonlinear, RCIT-style; Strobl, Zhang & Visweswaran 2019): each variable gets a block of
  features [x, sqrt(2) cos(w x + b)] with random Fourier frequencies w ~ N(0, 1/sigma^2), sigma the
  median pairwise distance (RCIT's heuristic, over 5000 random row pairs). The features of x_j and
  y_i are ridge-residualised on the feature blocks of the conditioning set and the statistic is
  T = n ||Cov(res_x, res_y)||_F^2. Its null (a weighted sum of chi-square_1 with weights
  eig(Sigma_x|Z) x eig(Sigma_y|Z), exact when the residuals are independent) is approximated by a
  gamma with the same mean and variance (RCIT's Satterthwaite-Welch option; needs only traces, so it
  vectorises). Reduction, documented: the conditioning set of output i is not all other inputs but
  its candidate parents, the (at most `max_condition`) inputs dependent on y_i at `screen_alpha`
  either marginally (rff) or linearly given all inputs (fisherz), ranked by the larger of the two
  scores; conditioning features are additive (one block
  per variable), which is exact for additive structural equations and removes no interaction
  between conditioning variables. Leaving x_j out of its own conditioning set costs one small
  partitioned inverse per pair, not one regression per pair.

`action_squares=True` (fisherz) adds each action's squared deviation from its mean as a second
input feature of that action: an effect symmetric in an action (a quadratic control cost, when the
actions centre on zero) has no linear correlation with it, and the linear test alone misses it.

`conditioning="backward"` (both tests) is a PC-style variant: start from the full conditioning set
and repeatedly drop, in one vectorised sweep per round, every input that tests independent of y_i
given the current parent set, until nothing changes; each surviving edge is tested given the final
parents of its output (smaller conditioning sets, more power when inputs are strongly correlated).

Influence score in [0, 1] (what `threshold` cuts): for `fisherz` |r_ji|, the partial correlation;
for `rff` the normalised partial cross-covariance ||C_xy|Z||_F / sqrt(||C_xx|Z||_F ||C_yy|Z||_F),
which is <= 1 by Cauchy-Schwarz and equals |r| for one linear feature per side. Both say how much of
the output's variation left after the conditioning set goes with this input, independent of the
sample count (unlike the p-value, which at 20k samples rejects for tiny effects).

Degenerate data never reach a matrix inverse: non-finite values and fewer than
`max(min_samples, n_inputs + 10)` rows are ValueErrors; constant inputs/outputs and inputs that are
an exact linear combination of earlier inputs (duplicates) are excluded, listed with the reason in
`graph.meta`, and get no edges (p-value 1, score 0). An output that is an exact linear function of
the inputs (residual variance < 1e-8 of its variance) is listed in `meta["deterministic_outputs"]`;
its residual variance is floored so its true parents get r ~ 1 instead of 0/0.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from c2net_jax.data import Transitions
from c2net_jax.discover.citests import (
  collinear_columns,
  fisherz_all,
  fisherz_masked,
  moments_blocks,
  rff_core,
)
from c2net_jax.discover.config import DiscoverConfig
from c2net_jax.graph import CausalGraph

_DETERMINISTIC = 1e-8  # below this residual fraction an output is reported as deterministic


# --- the stage ----------------------------------------------------------------------------------------
def _check_finite(x: np.ndarray, names: Sequence[str], what: str) -> None:
  bad = ~np.isfinite(x)
  if bad.any():
    cols = [names[j] for j in np.flatnonzero(bad.any(axis=0))]
    raise ValueError(
      f"discover: {int(bad.any(axis=1).sum())} rows have NaN/inf {what} "
      f"(columns: {', '.join(cols[:10])}{' ...' if len(cols) > 10 else ''}); clean the data first"
    )


def discover_arrays(
  inputs: np.ndarray,
  outputs: np.ndarray,
  input_names: Sequence[str],
  output_names: Sequence[str],
  n_state: int,
  config: DiscoverConfig = DiscoverConfig(),
  meta: dict[str, Any] | None = None,
) -> CausalGraph:
  """`discover_graph` on raw arrays: inputs [N, n_in], outputs [N, n_out] with their names; the
  inputs after the first `n_state` are the actions."""
  if config.action_squares:
    return _with_action_squares(inputs, outputs, input_names, output_names, n_state, config, meta)
  t0 = time.perf_counter()
  inputs, outputs = np.asarray(inputs, np.float64), np.asarray(outputs, np.float64)
  n, p = inputs.shape
  q = outputs.shape[1]
  if outputs.shape[0] != n or len(input_names) != p or len(output_names) != q:
    raise ValueError("discover: inputs, outputs and their names disagree in size")
  _check_finite(inputs, input_names, "inputs")
  _check_finite(outputs, output_names, "outputs")
  need = max(config.min_samples, p + 10)
  if n < need:
    raise ValueError(f"discover: {n} samples is too few for {p} inputs (need at least {need})")

  excluded_in: dict[str, str] = {}
  excluded_out: dict[str, str] = {}
  with jax.enable_x64(True):
    mom = moments_blocks(inputs, outputs)
    mean_np = np.concatenate([np.asarray(mom["mean_x"]), np.asarray(mom["mean_y"])])
    sd_np = np.concatenate([np.asarray(mom["sd_x"]), np.asarray(mom["sd_y"])])
    corr_np = np.asarray(mom["cxx"])
    const = (np.concatenate([np.ptp(inputs, axis=0), np.ptp(outputs, axis=0)]) == 0) | (
      sd_np <= 1e-12 * np.abs(mean_np)
    )
    for j in np.flatnonzero(const[:p]):
      excluded_in[input_names[j]] = "constant"
    for i in np.flatnonzero(const[p:]):
      excluded_out[output_names[i]] = "constant"
    dup = collinear_columns(corr_np, [j for j in range(p) if not const[j]], config.collinear_tol)
    for j, like in dup.items():
      same = abs(corr_np[j, like]) > 1 - config.collinear_tol
      excluded_in[input_names[j]] = (
        f"duplicate of {input_names[like]}" if same else "linear combination of earlier inputs"
      )
    kin = np.array([j for j in range(p) if input_names[j] not in excluded_in], int)
    kout = np.array([i for i in range(q) if not const[p + i]], int)
    pval = np.ones((p, q))
    score = np.zeros((p, q))
    extra: dict[str, Any] = {}
    if len(kin) and len(kout):
      cols_in, cols_out = jnp.asarray(kin), jnp.asarray(kout)
      sxx = mom["cxx"][cols_in[:, None], cols_in[None, :]]
      sxy = mom["cxy"][cols_in[:, None], cols_out[None, :]]
      syy = mom["cyy"][cols_out]
      rss = None
      if config.test == "fisherz":
        if config.conditioning == "all":
          r, pv, rss = fisherz_all(sxx, sxy, syy, float(n))
          rounds = 1
        else:
          mask = np.ones((len(kin), len(kout)), bool)
          pv_acc, r_acc = np.ones(mask.shape), np.zeros(mask.shape)
          for rounds in range(1, config.max_prune_iters + 1):
            r, pv, rss = fisherz_masked(sxx, sxy, syy, jnp.asarray(mask), float(n))
            r, pv = np.asarray(r), np.asarray(pv)
            pv_acc[mask], r_acc[mask] = pv[mask], r[mask]
            keep = mask & (pv < config.alpha)
            if np.array_equal(keep, mask):
              break
            mask = keep
          r, pv = r_acc, pv_acc
        sub_p, sub_s = np.asarray(pv), np.abs(np.asarray(r))
        rss = np.asarray(rss)
        extra["prune_rounds"] = rounds
      else:
        r, lin_p, rss = fisherz_all(sxx, sxy, syy, float(n))  # screen + deterministic-output flags
        rss = np.asarray(rss)
        x, y = jnp.asarray(inputs), jnp.asarray(outputs)  # the raw data is needed by rff only
        xs = (x[:, cols_in] - mom["mean_x"][cols_in]) / mom["sd_x"][cols_in]  # kept columns: sd > 0
        ys = (y[:, cols_out] - mom["mean_y"][cols_out]) / mom["sd_y"][cols_out]
        out = rff_core(
          xs,
          ys,
          jax.random.PRNGKey(config.seed),
          config,
          (np.asarray(lin_p), np.abs(np.asarray(r))),
        )
        sub_p, sub_s = out["pvalue"], out["score"]
        extra.update(
          untested_pairs=int(out["untested"].sum()),
          prune_rounds=out["rounds"],
          max_candidates=int(out["candidates_per_output"].max(initial=0)),
        )
      pval[np.ix_(kin, kout)] = sub_p
      score[np.ix_(kin, kout)] = sub_s
      extra["deterministic_outputs"] = [
        output_names[kout[i]] for i in np.flatnonzero(rss < _DETERMINISTIC)
      ]
  adjacency = (pval < config.alpha) & (score > config.threshold)
  info = dict(meta or {})
  info.update(
    test=config.test,
    alpha=config.alpha,
    threshold=config.threshold,
    conditioning=config.conditioning,
    n_samples=n,
    excluded_inputs=excluded_in,
    excluded_outputs=excluded_out,
    config=dataclasses.asdict(config),
    seconds=round(time.perf_counter() - t0, 3),
    **extra,
  )
  return CausalGraph(
    tuple(input_names),
    tuple(output_names),
    n_state,
    adjacency,
    score.astype(np.float32),
    pval.astype(np.float64),
    info,
  )


def _with_action_squares(inputs, outputs, input_names, output_names, n_state, config, meta):
  """`DiscoverConfig.action_squares`: one Fisher-z pass over the inputs plus each action's squared
  deviation from its mean, folded back onto the actions (the smaller p-value of the two terms,
  doubled, with that term's score)."""
  inputs = np.asarray(inputs, np.float64)
  actions = inputs[:, n_state:]
  squares = (actions - actions.mean(axis=0)) ** 2
  names = [*input_names, *(f"{name}^2" for name in input_names[n_state:])]
  plain = dataclasses.replace(config, action_squares=False)
  g = discover_arrays(
    np.concatenate([inputs, squares], axis=1), outputs, names, output_names, n_state, plain, meta
  )
  p = len(input_names)
  pval, score = g.pvalue[:p].copy(), g.score[:p].copy()
  sq_p, sq_s = g.pvalue[p:], g.score[p:]
  lin_p, lin_s = pval[n_state:], score[n_state:]
  squared_wins = sq_p < lin_p
  pval[n_state:] = np.minimum(2 * np.where(squared_wins, sq_p, lin_p), 1.0)
  score[n_state:] = np.where(squared_wins, sq_s, lin_s)
  adjacency = (pval < config.alpha) & (score > config.threshold)
  info = dict(g.meta)
  info.update(
    # a squared feature is reported through its action
    excluded_inputs={k: v for k, v in info["excluded_inputs"].items() if not k.endswith("^2")},
    config=dataclasses.asdict(config),
    squared_edges=int((adjacency[n_state:] & squared_wins).sum()),
  )
  return CausalGraph(tuple(input_names), tuple(output_names), n_state, adjacency, score, pval, info)


def discover_graph(data: Transitions, config: DiscoverConfig = DiscoverConfig()) -> CausalGraph:
  """The causal graph inputs [s_t, a_t] -> outputs [s_t+1, reward components] of a transitions set."""
  spec = data.spec
  meta = {
    "env": spec.name,
    "data_meta": {k: v for k, v in data.meta.items() if k in ("policy", "collect", "seed")},
    **data.identity,  # the graph belongs to the env of its data
  }
  return discover_arrays(
    data.inputs(), data.outputs(), spec.input_names, spec.output_names, spec.obs_size, config, meta
  )


def edge_metrics(adjacency: np.ndarray, true_adjacency: np.ndarray) -> dict[str, float]:
  """Precision, recall and F1 of predicted edges against the true bipartite adjacency."""
  pred, true = np.asarray(adjacency, bool), np.asarray(true_adjacency, bool)
  if pred.shape != true.shape:
    raise ValueError(f"edge_metrics: shapes {pred.shape} and {true.shape} differ")
  tp = int(np.sum(pred & true))
  precision = tp / max(int(pred.sum()), 1)
  recall = tp / max(int(true.sum()), 1)
  f1 = 2 * precision * recall / max(precision + recall, 1e-12)
  return {
    "precision": precision,
    "recall": recall,
    "f1": f1,
    "true_positives": tp,
    "false_positives": int(np.sum(pred & ~true)),
    "false_negatives": int(np.sum(~pred & true)),
  }
