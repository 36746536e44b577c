"""The report page's tables of a run's summary.json: held-out statistics with CIs, the chosen
(lambda, tau), the causal weights, the sweep and the comparison of several runs."""

from __future__ import annotations

import math
from typing import Any

from c2net_jax.report.html.format import esc, fmt, fmt_ci, num, wilson_ci


def _stat_row(label: str, s: dict[str, Any], spec: str = ".2f") -> str:
  p = num(s.get("paired_p"))
  return (
    f"<tr><th>{esc(label)}</th>"
    f"<td>{fmt(s['baseline_mean'], spec)} <span class='ci'>{fmt_ci(s.get('baseline_ci'), spec)}</span></td>"
    f"<td>{fmt(s['treated_mean'], spec)} <span class='ci'>{fmt_ci(s.get('treated_ci'), spec)}</span></td>"
    f"<td>{fmt(s['diff_mean'], '+' + spec)} <span class='ci'>{fmt_ci(s.get('diff_ci'), spec)}</span></td>"
    f"<td>{fmt(s.get('pct_change'), '+.1f')} %</td>"
    f"<td>{'n/a' if not math.isfinite(p) else format(p, '.3g')}</td></tr>"
  )


def summary_table(summary: dict[str, Any]) -> str:
  """The held-out statistics with 95 % CIs as an HTML table."""
  h = summary["heldout"]
  ret = h["return"]
  n = int(ret["n"])
  rows = [_stat_row("return", ret)]
  for name, s in h.get("components", {}).items():
    rows.append(_stat_row(f"component {name}", s))
  for w, s in h.get("windows", {}).items():
    rows.append(_stat_row(f"return, first {w} steps", s))
  fr = h.get("fall_rate")
  if fr is not None:
    lo_b, hi_b = wilson_ci(fr["baseline"], n)
    lo_t, hi_t = wilson_ci(fr["treated"], n)
    rows.append(
      f"<tr><th>fall rate <span class='ci'>(Wilson CI)</span></th>"
      f"<td>{fmt(fr['baseline'], '.3f')} <span class='ci'>[{lo_b:.3f}, {hi_b:.3f}]</span></td>"
      f"<td>{fmt(fr['treated'], '.3f')} <span class='ci'>[{lo_t:.3f}, {hi_t:.3f}]</span></td>"
      f"<td>{num(fr['treated']) - num(fr['baseline']):+.3f}</td><td></td><td></td></tr>"
    )
  el = h.get("episode_length")
  if el is not None:
    rows.append(
      f"<tr><th>mean episode length</th><td>{fmt(el['baseline'], '.1f')}</td>"
      f"<td>{fmt(el['treated'], '.1f')}</td><td></td><td></td><td></td></tr>"
    )
  return (
    f'<table class="summary"><caption>Held-out seeds, {n} paired episodes per arm; 95 % CIs in '
    "brackets</caption><thead><tr><th>metric</th><th>uncorrected</th><th>corrected</th>"
    "<th>difference</th><th>change</th><th>paired p</th></tr></thead><tbody>"
    + "".join(rows)
    + "</tbody></table>"
  )


def choice_sentence(summary: dict[str, Any]) -> str:
  """The headline: the (lambda, tau) chosen on validation seeds and its held-out result."""
  c, arm, r = summary["chosen"], summary["heldout_arm"], summary["heldout"]["return"]
  if c["correction_helps_on_validation"]:
    chosen = f"lambda = {c['lam']:g}, tau = {c['tau']:g} chosen on validation seeds"
  else:
    chosen = (
      "no (lambda, tau) beat the uncorrected policy on validation seeds, so lambda = 0 is chosen; "
      f"shown: the best validation arm lambda = {arm['lam']:g}, tau = {arm['tau']:g}, not chosen"
    )
  p = num(r["paired_p"])
  sig = "significant" if p < 0.05 else "not significant"
  return (
    f"{chosen}. Held-out return {fmt(r['baseline_mean'])} \u2192 {fmt(r['treated_mean'])} "
    f"({fmt(r['pct_change'], '+.1f')} %, 95 % CI of the difference {fmt_ci(r['diff_ci'])}, "
    f"paired p = {p:.3g}: {sig})."
  )


def weights_table(summary: dict[str, Any]) -> str:
  """The precomputed causal weights W[action, reward] and each action's mean gain (empty if none)."""
  pw = summary.get("precomputed_weights")
  if not pw:
    return ""
  gains = summary["heldout"].get("actions", {}).get("mean_gain", {})
  head = "".join(f"<th>{esc(r)}</th>" for r in pw["rewards"]) + (
    "<th>mean gain</th>" if gains else ""
  )
  body = "".join(
    f"<tr><th>{esc(a)}</th>"
    + "".join(f"<td>{fmt(v, '+.4g')}</td>" for v in row)
    + (f"<td>{fmt(gains.get(a), '.3f')}</td>" if gains else "")
    + "</tr>"
    for a, row in zip(pw["actions"], pw["W"])
  )
  return (
    '<table class="weights"><caption>Causal weights W[action, reward] the correction used '
    "(precomputed) and each action's mean gain on held-out seeds</caption><thead><tr><th></th>"
    + head
    + f"</tr></thead><tbody>{body}</tbody></table>"
  )


def grid_table(summary: dict[str, Any]) -> str:
  """Every (lambda, tau) of the sweep, folded in a <details> (empty if the run has no grid)."""
  grid = summary.get("grid") or []
  if not grid:
    return ""
  rows = "".join(
    f"<tr><td>{g['lam']:g}</td><td>{g['tau']:g}</td><td>{fmt(g.get('val_mean'))}</td>"
    f"<td>{fmt(g.get('val_pct_change'), '+.2f')}</td><td>{fmt(g.get('val_paired_p'), '.3g')}</td>"
    f"<td>{fmt(g.get('heldout_mean'))}</td></tr>"
    for g in grid
  )
  return (
    "<details><summary>Every (lambda, tau) of the sweep</summary><table class='grid'><thead><tr>"
    "<th>lambda</th><th>tau</th><th>validation mean</th><th>validation change %</th>"
    "<th>validation paired p</th><th>held-out mean</th></tr></thead>"
    f"<tbody>{rows}</tbody></table></details>"
  )


def comparison_table(sections: list[dict[str, Any]]) -> str:
  """One row per `run_section` of several runs: chosen arm, returns with CIs, p, fall rates."""
  rows = []
  for k, s in enumerate(sections):
    sm = s["summary"]
    r, fr, arm = sm["heldout"]["return"], sm["heldout"].get("fall_rate", {}), sm["heldout_arm"]
    chosen = sm["chosen"]
    choice = (
      f"({chosen['lam']:g}, {chosen['tau']:g})"
      if chosen["correction_helps_on_validation"]
      else f"lambda = 0 (shown: ({arm['lam']:g}, {arm['tau']:g}))"
    )
    rows.append(
      f"<tr><td><a href='#run-{k}'>{esc(s['title'])}</a></td><td>{esc(choice)}</td>"
      f"<td>{int(r['n'])}</td><td>{fmt(r['baseline_mean'])} <span class='ci'>{fmt_ci(r['baseline_ci'])}</span></td>"
      f"<td>{fmt(r['treated_mean'])} <span class='ci'>{fmt_ci(r['treated_ci'])}</span></td>"
      f"<td>{fmt(r['pct_change'], '+.1f')} % <span class='ci'>{fmt_ci(r['diff_ci'])}</span></td>"
      f"<td>{fmt(r['paired_p'], '.3g')}</td>"
      f"<td>{fmt(fr.get('baseline'), '.3f')} / {fmt(fr.get('treated'), '.3f')}</td></tr>"
    )
  return (
    '<table class="comparison"><caption>Runs compared (held-out seeds; 95 % CIs)</caption><thead><tr>'
    "<th>run</th><th>chosen (lambda, tau)</th><th>episodes</th><th>uncorrected</th>"
    "<th>corrected</th><th>change [CI of diff]</th><th>paired p</th><th>falls unc. / corr.</th>"
    "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>"
  )
