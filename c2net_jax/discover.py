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
import functools
import math
import time
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from jax.scipy.linalg import cho_solve, solve_triangular
from jax.scipy.special import erfc, gammaincc

from c2net_jax.data import Transitions
from c2net_jax.graph import CausalGraph

TESTS = ("fisherz", "rff")
CONDITIONINGS = ("all", "backward")
_RSS_FLOOR = (
  1e-10  # residual-variance floor (fraction of the output variance) for deterministic outputs
)
_DETERMINISTIC = 1e-8  # below this residual fraction an output is reported as deterministic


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


# --- shared statistics --------------------------------------------------------------------------------
def fisherz_pvalue(r: jax.Array, n: float, k: jax.Array | float) -> jax.Array:
  """causal-learn's Fisher-z p-value of partial correlation `r` given `k` conditioning variables, n rows."""
  eps = jnp.finfo(r.dtype).eps
  r = jnp.where(jnp.abs(r) >= 1.0, (1.0 - eps) * jnp.sign(r), r)
  z = 0.5 * jnp.log((1.0 + r) / (1.0 - r))
  stat = jnp.sqrt(jnp.maximum(n - k - 3.0, 1.0)) * jnp.abs(z)
  return erfc(stat / math.sqrt(2.0))  # = 2 (1 - Phi(stat)), without the cancellation


def moments_blocks(x, y) -> dict[str, jax.Array]:
  """`_moments_blocks` (float64) on the default backend; on CPU through NumPy's BLAS, whose float64
  matrix products run about 2x faster there than XLA's. Returns JAX arrays either way."""
  if jax.default_backend() != "cpu":
    return _moments_blocks(jnp.asarray(x, jnp.float64), jnp.asarray(y, jnp.float64))
  x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
  n = x.shape[0]
  out = {}
  for a, tag in ((x, "x"), (y, "y")):
    mean = a.mean(axis=0)
    ac = a - mean
    sd = np.sqrt(np.mean(ac * ac, axis=0))
    ac /= np.where(sd > 0, sd, 1.0)
    out[f"mean_{tag}"], out[f"sd_{tag}"], out[tag] = mean, sd, ac
  xs, ys = out.pop("x"), out.pop("y")
  out.update(cxx=xs.T @ xs / n, cxy=xs.T @ ys / n, cyy=np.einsum("ni,ni->i", ys, ys) / n)
  return {k: jnp.asarray(v) for k, v in out.items()}


@jax.jit
def _moments_blocks(x: jax.Array, y: jax.Array) -> dict[str, jax.Array]:
  """Column means, population sds and the correlation blocks the tests need: inputs x inputs
  (`cxx`), inputs x outputs (`cxy`) and the outputs' diagonal (`cyy`, 1 or 0 for constants).

  Skipping the outputs x outputs block makes this ~2x cheaper than the full correlation matrix of
  [x, y], and these two products are most of discovery's cost at humanoid size.
  """

  def standardise(a):
    mean = jnp.mean(a, axis=0)
    ac = a - mean
    sd = jnp.sqrt(jnp.mean(ac * ac, axis=0))
    return mean, sd, ac / jnp.where(sd > 0, sd, 1.0)

  (mx, sx, xs), (my, sy, ys) = standardise(x), standardise(y)
  n = x.shape[0]
  return {
    "mean_x": mx,
    "sd_x": sx,
    "mean_y": my,
    "sd_y": sy,
    "cxx": xs.T @ xs / n,
    "cxy": xs.T @ ys / n,
    "cyy": jnp.sum(ys * ys, axis=0) / n,
  }


def _collinear_columns(corr: np.ndarray, candidates: Sequence[int], tol: float) -> dict[int, int]:
  """Columns (of `candidates`, in order) in the span of earlier kept ones -> the kept column most like it.

  An incremental Cholesky factorisation of the correlation matrix: the squared pivot of column j is
  its residual variance given the columns kept before it.
  """
  idx = np.asarray(list(candidates), int)
  if idx.size:  # fast path: one factorisation; its squared pivots are the same residual variances
    try:
      pivots2 = np.diagonal(np.linalg.cholesky(corr[np.ix_(idx, idx)])) ** 2
      if np.all(pivots2 >= tol * np.diagonal(corr)[idx]):
        return {}
    except np.linalg.LinAlgError:
      pass
  kept: list[int] = []
  factor = np.zeros((0, 0))
  dropped: dict[int, int] = {}
  for j in candidates:
    if kept:
      row = scipy.linalg.solve_triangular(factor, corr[kept, j], lower=True)
      pivot2 = corr[j, j] - row @ row
    else:
      row, pivot2 = np.zeros(0), corr[j, j]
    if pivot2 < tol * corr[j, j]:
      dropped[j] = kept[int(np.argmax(np.abs(corr[kept, j])))]
      continue
    m = len(kept)
    new = np.zeros((m + 1, m + 1))
    new[:m, :m] = factor
    new[m, :m] = row
    new[m, m] = math.sqrt(pivot2)
    factor = new
    kept.append(j)
  return dropped


# --- fisherz ------------------------------------------------------------------------------------------
def _inv_diag(chol: jax.Array) -> jax.Array:
  """diag(A^-1) from the lower Cholesky factor of A (batched over leading axes)."""
  eye = jnp.broadcast_to(jnp.eye(chol.shape[-1], dtype=chol.dtype), chol.shape)
  linv = solve_triangular(chol, eye, lower=True)
  return jnp.sum(linv * linv, axis=-2)


@jax.jit
def _fisherz_all(sxx, sxy, syy, n):
  """Partial correlation and p-value of every (input, output) pair given all other inputs."""
  p = sxx.shape[0]
  chol = jnp.linalg.cholesky(sxx)
  coef = cho_solve((chol, True), sxy)  # [p, q] standardised regression coefficients
  rss = jnp.maximum(syy - jnp.sum(sxy * coef, axis=0), _RSS_FLOOR * syy)
  r = coef / jnp.sqrt(coef * coef + rss[None, :] * _inv_diag(chol)[:, None])
  return r, fisherz_pvalue(r, n, p - 1.0), rss / syy


@jax.jit
def _fisherz_masked(sxx, sxy, syy, mask, n):
  """As `_fisherz_all` with output i regressed only on the inputs in mask[:, i]; untested pairs get p = 1."""
  p = sxx.shape[0]
  m = mask.T.astype(sxx.dtype)  # [q, p]
  eye = jnp.eye(p, dtype=sxx.dtype)
  a = sxx[None] * m[:, :, None] * m[:, None, :] + eye[None] * (1.0 - m)[:, :, None]
  rhs = sxy.T * m  # [q, p]
  chol = jnp.linalg.cholesky(a)
  coef = cho_solve((chol, True), rhs[..., None])[..., 0]
  rss = jnp.maximum(syy - jnp.sum(rhs * coef, axis=1), _RSS_FLOOR * syy)
  r = m * coef / jnp.sqrt(coef * coef + rss[:, None] * _inv_diag(chol))
  k = jnp.sum(m, axis=1, keepdims=True) - 1.0
  pval = jnp.where(m > 0, fisherz_pvalue(r, n, k), 1.0)
  return r.T, pval.T, rss / syy


def fisherz_all_pairs(inputs: np.ndarray, outputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """(p-value, partial correlation), both [n_inputs, n_outputs], of x_j ⟂ y_i | all other inputs.

  The low-level kernel of `discover_graph(test="fisherz")` on clean data (no exclusions, no checks).
  """
  with jax.enable_x64(True):
    m = moments_blocks(inputs, outputs)
    r, pval, _ = _fisherz_all(m["cxx"], m["cxy"], m["cyy"], float(inputs.shape[0]))
    return np.asarray(pval), np.asarray(r)


# --- rff (RCIT-style) ---------------------------------------------------------------------------------
def _median_bandwidth(key: jax.Array, xs: jax.Array, num_pairs: int) -> jax.Array:
  """Per column, the median |x_a - x_b| over `num_pairs` random pairs of distinct rows (1 where 0).

  RCIT's median heuristic, estimated from random pairs instead of all pairs of 500 rows (same
  target, no O(500^2) sort per column; the partition-based median runs on the host).
  """
  n = xs.shape[0]
  k_a, k_b = jax.random.split(key)
  a = jax.random.randint(k_a, (num_pairs,), 0, n)
  b = (a + jax.random.randint(k_b, (num_pairs,), 1, n)) % n
  sigma = np.median(np.abs(np.asarray(xs[a] - xs[b])), axis=0)
  return jnp.asarray(np.where(sigma > 0, sigma, 1.0), xs.dtype)


def _features(x: jax.Array, freq: jax.Array, phase: jax.Array) -> jax.Array:
  """[rows, d] -> [rows, d, 1 + F]: each variable itself, then sqrt(2) cos(w x + b)."""
  return jnp.concatenate(
    [x[..., None], math.sqrt(2.0) * jnp.cos(x[..., None] * freq + phase)], axis=-1
  )


@jax.jit
def _feature_grams(xs, ys, fx, px, fy, py, weight):
  """Centred feature covariances, accumulated over row chunks.

  xs [c, rows, p], ys [c, rows, q] (chunked, zero-padded; weight [c, rows] is 1 on real rows).
  Returns G_in [p*Fc, p*Fc], G_io [p*Fc, q*Ft] and the outputs' own blocks G_oo [q, Ft, Ft].
  """
  p, q = xs.shape[-1], ys.shape[-1]
  fc, ft = fx.shape[-1] + 1, fy.shape[-1] + 1

  def body(acc, chunk):
    x, y, w = chunk
    phi = (
      jnp.concatenate(
        [
          _features(x, fx, px).reshape(x.shape[0], p * fc),
          _features(y, fy, py).reshape(x.shape[0], q * ft),
        ],
        axis=1,
      )
      * w[:, None]
    )
    s, g = acc
    return (s + phi.sum(0), g + phi.T @ phi), None

  d = p * fc + q * ft
  init = (jnp.zeros(d, xs.dtype), jnp.zeros((d, d), xs.dtype))
  (s, g), _ = jax.lax.scan(body, init, (xs, ys, weight))
  n = jnp.sum(weight)
  g = g / n - jnp.outer(s / n, s / n)
  m = p * fc
  g_oo = jnp.diagonal(g[m:, m:].reshape(q, ft, q, ft), axis1=0, axis2=2).transpose(2, 0, 1)
  return g[:m, :m], g[:m, m:], g_oo


def _gamma_test(cxy, cxx, cyy, n):
  """RCIT statistic, gamma-approximated p-value and normalised score from (partial) covariance blocks."""
  stat = n * jnp.sum(cxy * cxy, axis=(-2, -1))
  tx, ty = jnp.trace(cxx, axis1=-2, axis2=-1), jnp.trace(cyy, axis1=-2, axis2=-1)
  fx, fy = jnp.sqrt(jnp.sum(cxx * cxx, axis=(-2, -1))), jnp.sqrt(jnp.sum(cyy * cyy, axis=(-2, -1)))
  tiny = jnp.finfo(cxy.dtype).tiny
  mean = jnp.maximum(tx * ty, tiny)
  var = jnp.maximum(2.0 * (fx * fy) ** 2, tiny)
  pval = gammaincc(mean * mean / var, stat * mean / var)
  score = jnp.sqrt(jnp.sum(cxy * cxy, axis=(-2, -1))) / jnp.sqrt(jnp.maximum(fx * fy, tiny))
  return pval, jnp.clip(score, 0.0, 1.0)


@functools.partial(jax.jit, static_argnames=("fc", "ft"))
def _rff_marginal(g_in, g_io, g_oo, n, *, fc: int, ft: int):
  """Unconditional test of every pair on the test features: p-value and score, [p, q]."""
  pin, q = g_in.shape[0] // fc, g_oo.shape[0]
  blocks = g_in.reshape(pin, fc, pin, fc)
  cxx = jnp.diagonal(blocks, axis1=0, axis2=2).transpose(2, 0, 1)[:, :ft, :ft]  # [p, ft, ft]
  cxy = g_io.reshape(pin, fc, q, ft)[:, :ft].transpose(0, 2, 1, 3)  # [p, q, ft, ft]
  return _gamma_test(cxy, cxx[:, None], g_oo[None], n)


@functools.partial(jax.jit, static_argnames=("fc", "ft"))
def _rff_conditional(g_in, g_io, g_oo, cand, cmask, n, ridge, *, fc: int, ft: int):
  """x_c ⟂ y_i | the other valid candidates of output i, for every slot of cand [q, K].

  Per output, one inverse of the ridge-regularised joint covariance of (candidate blocks, y block);
  the partial covariance of (block c, y) given the rest is the inverse of its (block c, y) sub-block.
  Returns p-value and score, [q, K] (p = 1, score = 0 where cmask is False).
  """
  pin, (q, k) = g_in.shape[0] // fc, cand.shape
  dt = g_in.dtype
  gin4 = g_in.reshape(pin, fc, pin, fc)
  gio4 = g_io.reshape(pin, fc, q, ft)
  size = k * fc + ft
  eye = jnp.eye(size, dtype=dt)
  eye_sub = jnp.eye(fc + ft, dtype=dt)

  def one_output(i, c, m):
    s_in = gin4[c[:, None], :, c[None, :], :].transpose(0, 2, 1, 3).reshape(k * fc, k * fc)
    s_iy = gio4[c, :, i, :].reshape(k * fc, ft)
    mm = jnp.repeat(m.astype(dt), fc)
    s_in = s_in * mm[:, None] * mm[None, :] + jnp.diag(
      1.0 - mm
    )  # unused slots: decoupled unit blocks
    s_iy = s_iy * mm[:, None]
    joint = jnp.block([[s_in, s_iy], [s_iy.T, g_oo[i]]]) + ridge * eye
    omega = cho_solve((jnp.linalg.cholesky(joint), True), eye)

    def one_slot(s):
      idx = jnp.concatenate([s * fc + jnp.arange(fc), k * fc + jnp.arange(ft)])
      sub = omega[idx[:, None], idx[None, :]]
      cond = cho_solve((jnp.linalg.cholesky(sub), True), eye_sub) - ridge * eye_sub
      return cond[:ft, fc:], cond[:ft, :ft], cond[fc:, fc:]

    cxy, cxx, cyy = jax.vmap(one_slot)(jnp.arange(k))
    return _gamma_test(cxy, cxx, cyy, n)

  pval, score = jax.vmap(one_output)(jnp.arange(q), cand, cmask)
  return jnp.where(cmask, pval, 1.0), jnp.where(cmask, score, 0.0)


def _rff_grams(key: jax.Array, xs: jax.Array, ys: jax.Array, config: DiscoverConfig):
  """Random Fourier features of standardised inputs / outputs and their centred covariances."""
  k_bx, k_by, k_fx, k_fy, k_px, k_py = jax.random.split(key, 6)
  (n, p), q = xs.shape, ys.shape[1]
  dc, dtest = config.num_condition_features, config.num_features
  sx = _median_bandwidth(k_bx, xs, config.bandwidth_pairs)
  sy = _median_bandwidth(k_by, ys, config.bandwidth_pairs)
  fx = jax.random.normal(k_fx, (p, dc), xs.dtype) / sx[:, None]
  fy = jax.random.normal(k_fy, (q, dtest), xs.dtype) / sy[:, None]
  px = jax.random.uniform(k_px, (p, dc), xs.dtype, 0.0, 2 * math.pi)
  py = jax.random.uniform(k_py, (q, dtest), xs.dtype, 0.0, 2 * math.pi)
  chunk = min(config.chunk_size, n)
  nc = -(-n // chunk)
  pad = nc * chunk - n
  weight = jnp.concatenate([jnp.ones(n, xs.dtype), jnp.zeros(pad, xs.dtype)]).reshape(nc, chunk)
  xs_c = jnp.pad(xs, ((0, pad), (0, 0))).reshape(nc, chunk, p)
  ys_c = jnp.pad(ys, ((0, pad), (0, 0))).reshape(nc, chunk, q)
  return _feature_grams(xs_c, ys_c, fx, px, fy, py, weight)


def _rff_core(
  xs, ys, key, config: DiscoverConfig, linear: tuple[np.ndarray, np.ndarray]
) -> dict[str, np.ndarray]:
  """The rff test on clean standardised data: p-value, score [p, q] and bookkeeping.

  `linear` = (p-value, |partial correlation|) of fisherz given all inputs: an input enters the
  screen if it is marginally (rff) or linearly-partially dependent on the output at screen_alpha,
  and candidates are ranked by the larger of the two scores (the partial correlation keeps direct
  drivers, such as an actuator's torque, ahead of inputs that are merely correlated with the output
  through redundant observations).
  """
  n, p = xs.shape
  fc, ft = config.num_condition_features + 1, config.num_features + 1
  g_in, g_io, g_oo = _rff_grams(key, xs, ys, config)
  mp, ms = _rff_marginal(g_in, g_io, g_oo, float(n), fc=fc, ft=ft)
  mp, ms = np.asarray(mp), np.asarray(ms)
  lp, lr = linear
  k = min(config.max_condition, p)
  screened = (mp < config.screen_alpha) | (lp < config.screen_alpha)
  rank = np.where(screened, np.maximum(ms, lr), -1.0)
  cand = np.argsort(-rank, axis=0, kind="stable")[:k].T  # [q, K]
  cmask = np.take_along_axis(rank.T, cand, axis=1) >= 0.0
  untested = screened.copy()
  untested[cand[cmask], np.nonzero(cmask)[0]] = False
  pval = np.where(screened, 1.0, mp)
  score = np.where(screened, 0.0, ms)
  rounds = 0
  for rounds in range(1, (config.max_prune_iters if config.conditioning == "backward" else 1) + 1):
    cp, cs = _rff_conditional(
      g_in, g_io, g_oo, jnp.asarray(cand), jnp.asarray(cmask), float(n), config.ridge, fc=fc, ft=ft
    )
    cp, cs = np.asarray(cp), np.asarray(cs)
    rows, cols = cand[cmask], np.nonzero(cmask)[0]
    pval[rows, cols], score[rows, cols] = cp[cmask], cs[cmask]
    keep = cmask & (cp < config.alpha)
    if config.conditioning != "backward" or np.array_equal(keep, cmask):
      break
    cmask = keep
  return {
    "pvalue": pval,
    "score": score,
    "untested": untested,
    "rounds": rounds,
    "candidates_per_output": cmask.sum(1),
  }


def rff_all_pairs(
  inputs: np.ndarray,
  outputs: np.ndarray,
  key: jax.Array,
  config: DiscoverConfig = DiscoverConfig(test="rff"),
) -> tuple[np.ndarray, np.ndarray]:
  """(p-value, score), both [n_inputs, n_outputs], of the rff test on clean data (no checks)."""
  with jax.enable_x64(True):
    x, y = jnp.asarray(inputs, jnp.float64), jnp.asarray(outputs, jnp.float64)
    m = moments_blocks(inputs, outputs)
    r, lin_p, _ = _fisherz_all(m["cxx"], m["cxy"], m["cyy"], float(inputs.shape[0]))
    xs = (x - m["mean_x"]) / jnp.where(m["sd_x"] > 0, m["sd_x"], 1.0)
    ys = (y - m["mean_y"]) / jnp.where(m["sd_y"] > 0, m["sd_y"], 1.0)
    out = _rff_core(xs, ys, key, config, (np.asarray(lin_p), np.abs(np.asarray(r))))
  return out["pvalue"], out["score"]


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
  """`discover_graph` on raw arrays: inputs [N, n_in], outputs [N, n_out] with their names."""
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
    dup = _collinear_columns(corr_np, [j for j in range(p) if not const[j]], config.collinear_tol)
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
          r, pv, rss = _fisherz_all(sxx, sxy, syy, float(n))
          rounds = 1
        else:
          mask = np.ones((len(kin), len(kout)), bool)
          pv_acc, r_acc = np.ones(mask.shape), np.zeros(mask.shape)
          for rounds in range(1, config.max_prune_iters + 1):
            r, pv, rss = _fisherz_masked(sxx, sxy, syy, jnp.asarray(mask), float(n))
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
        r, lin_p, rss = _fisherz_all(sxx, sxy, syy, float(n))  # screen + deterministic-output flags
        rss = np.asarray(rss)
        x, y = jnp.asarray(inputs), jnp.asarray(outputs)  # the raw data is needed by rff only
        xs = (x[:, cols_in] - mom["mean_x"][cols_in]) / mom["sd_x"][cols_in]  # kept columns: sd > 0
        ys = (y[:, cols_out] - mom["mean_y"][cols_out]) / mom["sd_y"][cols_out]
        out = _rff_core(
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


def discover_graph(data: Transitions, config: DiscoverConfig = DiscoverConfig()) -> CausalGraph:
  """The causal graph inputs [s_t, a_t] -> outputs [s_t+1, reward components] of a transitions set."""
  spec = data.spec
  meta = {
    "env": spec.name,
    "data_meta": {k: v for k, v in data.meta.items() if k in ("policy", "collect", "seed")},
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


# --- figure -------------------------------------------------------------------------------------------
def draw_graph(
  graph: CausalGraph, path_png: str | Path, max_edges: int = 150, title: str | None = None
) -> Path:
  """A bipartite drawing (inputs left, outputs right) of the strongest `max_edges` kept edges.

  States are blue, actions orange, rewards green; line width and opacity follow the score. Only
  variables touched by a drawn edge are shown, so humanoid-sized graphs stay legible. Uses
  matplotlib's Agg backend (no display, no graphviz binary) and writes atomically.
  """
  import io

  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  from c2net_jax import storage

  edges = graph.edges()[:max_edges]
  ins = sorted({graph.input_names.index(e[0]) for e in edges})
  outs = sorted({graph.output_names.index(e[1]) for e in edges})
  rows = max(len(ins), len(outs), 1)
  fig, ax = plt.subplots(figsize=(9, max(3.0, 0.28 * rows + 1.2)))
  y_in = {j: 1 - (k + 0.5) / max(len(ins), 1) for k, j in enumerate(ins)}
  y_out = {i: 1 - (k + 0.5) / max(len(outs), 1) for k, i in enumerate(outs)}
  for src, dst, s, _ in edges:
    j, i = graph.input_names.index(src), graph.output_names.index(dst)
    ax.plot(
      [0.3, 0.7],
      [y_in[j], y_out[i]],
      color="0.25",
      lw=0.4 + 2.6 * s,
      alpha=0.25 + 0.65 * s,
      solid_capstyle="round",
      zorder=1,
    )
  font = 8 if rows < 40 else 6
  for j, y in y_in.items():
    color = "#9ecae1" if j < graph.n_state else "#fdae6b"
    ax.scatter([0.3], [y], s=40, color=color, edgecolors="k", linewidths=0.5, zorder=2)
    ax.text(0.28, y, graph.input_names[j], ha="right", va="center", fontsize=font)
  for i, y in y_out.items():
    color = "#9ecae1" if i < graph.n_state else "#a1d99b"
    ax.scatter([0.7], [y], s=40, marker="s", color=color, edgecolors="k", linewidths=0.5, zorder=2)
    ax.text(0.72, y, graph.output_names[i], ha="left", va="center", fontsize=font)
  shown = (
    f"{len(edges)} of {graph.num_edges} edges"
    if graph.num_edges > len(edges)
    else f"{graph.num_edges} edges"
  )
  meta = graph.meta
  ax.set_title(
    title
    or f"{meta.get('env', 'causal graph')}: {meta.get('test', '')} "
    f"(alpha={meta.get('alpha', '')}, threshold={meta.get('threshold', '')}), {shown}",
    fontsize=10,
    pad=18,
  )
  for x, label in ((0.3, "inputs  s_t, a_t"), (0.7, "outputs  s_t+1, r_t")):
    ax.annotate(
      label,
      xy=(x, 1.0),
      xycoords="axes fraction",
      xytext=(0, 6),
      textcoords="offset points",
      ha="center",
      fontsize=9,
    )
  ax.set_xlim(0, 1)
  ax.set_ylim(-0.02, 1.02)
  ax.axis("off")
  if not edges:
    ax.text(0.5, 0.5, "no edges kept", ha="center", va="center")
  buf = io.BytesIO()
  fig.savefig(buf, format="png", dpi=min(110, 2400 / fig.get_figheight()), bbox_inches="tight")
  plt.close(fig)
  return storage.atomic_write_bytes(path_png, buf.getvalue())
