"""The conditional-independence tests of `c2net_jax.discover`, every pair at once: Fisher z
(linear-Gaussian) and the RCIT-style random-Fourier-feature test, with the statistics they share.
The module docstring of `c2net_jax.discover` states what each computes."""

from __future__ import annotations

import functools
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from jax.scipy.linalg import cho_solve, solve_triangular
from jax.scipy.special import erfc, gammaincc

from c2net_jax.discover.config import DiscoverConfig

RSS_FLOOR = (
  1e-10  # residual-variance floor (fraction of the output variance) for deterministic outputs
)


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


def collinear_columns(corr: np.ndarray, candidates: Sequence[int], tol: float) -> dict[int, int]:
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
def fisherz_all(sxx, sxy, syy, n):
  """Partial correlation and p-value of every (input, output) pair given all other inputs."""
  p = sxx.shape[0]
  chol = jnp.linalg.cholesky(sxx)
  coef = cho_solve((chol, True), sxy)  # [p, q] standardised regression coefficients
  rss = jnp.maximum(syy - jnp.sum(sxy * coef, axis=0), RSS_FLOOR * syy)
  r = coef / jnp.sqrt(coef * coef + rss[None, :] * _inv_diag(chol)[:, None])
  return r, fisherz_pvalue(r, n, p - 1.0), rss / syy


@jax.jit
def fisherz_masked(sxx, sxy, syy, mask, n):
  """As `_fisherz_all` with output i regressed only on the inputs in mask[:, i]; untested pairs get p = 1."""
  p = sxx.shape[0]
  m = mask.T.astype(sxx.dtype)  # [q, p]
  eye = jnp.eye(p, dtype=sxx.dtype)
  a = sxx[None] * m[:, :, None] * m[:, None, :] + eye[None] * (1.0 - m)[:, :, None]
  rhs = sxy.T * m  # [q, p]
  chol = jnp.linalg.cholesky(a)
  coef = cho_solve((chol, True), rhs[..., None])[..., 0]
  rss = jnp.maximum(syy - jnp.sum(rhs * coef, axis=1), RSS_FLOOR * syy)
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
    r, pval, _ = fisherz_all(m["cxx"], m["cxy"], m["cyy"], float(inputs.shape[0]))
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


def rff_core(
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
    r, lin_p, _ = fisherz_all(m["cxx"], m["cxy"], m["cyy"], float(inputs.shape[0]))
    xs = (x - m["mean_x"]) / jnp.where(m["sd_x"] > 0, m["sd_x"], 1.0)
    ys = (y - m["mean_y"]) / jnp.where(m["sd_y"] > 0, m["sd_y"], 1.0)
    out = rff_core(xs, ys, key, config, (np.asarray(lin_p), np.abs(np.asarray(r))))
  return out["pvalue"], out["score"]
