"""A self-contained HTML report of one or several finished pipeline runs.

One page, readable offline: figures are inlined as base64 data URIs, the causal graph is inline SVG
(each edge's `<title>` names its variables and weight, shown on hover; hovering a variable
highlights its edges), styles and the one small script are in the page, and nothing is fetched from
the network. Per run: the held-out result with 95 % CIs (return, reward components, short windows,
fall rates, episode lengths, action gains), the chosen (lambda, tau), the controls section if the
run has one, the pipeline's figures, the explanatory causal subgraph, an explanation of one
decision (`c2net_jax.explain`, or RUN/explain/ when `c2net explain` wrote it) and the videos that
`c2net video` wrote to RUN/video/ (inline up to `ReportConfig.inline_video_bytes`, else linked by a
path relative to the page). Several runs are laid out side by side after one comparison table.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

# The figures the pipeline's report stage writes, in page order.
FIGURES = (
  ("reward_curves.png", "Reward per step, corrected vs uncorrected"),
  ("raw_vs_corrected.png", "Held-out return, uncorrected vs corrected"),
  ("lambda_tau_heatmap.png", "The lambda x tau sweep"),
  ("forward_displacement.png", "Forward displacement"),
  ("fall_times.png", "Fall times"),
  ("causal_graph.png", "Discovered causal graph (all edges)"),
)
GROUP_COLOURS = {"state": "#4c72b0", "action": "#dd8452", "reward": "#55a868"}


@dataclasses.dataclass(frozen=True)
class ReportConfig:
  """What the page shows.

  `threshold`: the subgraph keeps edges above this normalised NCM edge weight. `explain`: explain
  one decision (episode `explain_episode`, step `explain_step`, reset seed `explain_seed`) when the
  run has no RUN/explain/explanation.md; it rolls the policy out in the MJX env (a compile).
  `inline_video_bytes`: larger videos are linked, not inlined."""

  threshold: float = 0.1
  explain: bool = True
  explain_episode: int = 0
  explain_step: int = 100
  explain_seed: int = 0
  unroll: int = 2
  inline_video_bytes: int = 16 * 2**20
  title: str | None = None

  def __post_init__(self):
    if not 0.0 <= self.threshold < 1.0:
      raise ValueError(f"threshold must be in [0, 1), got {self.threshold}")
    for name in ("explain_episode", "explain_step", "explain_seed", "inline_video_bytes"):
      if getattr(self, name) < 0:
        raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
    if self.unroll < 1:
      raise ValueError(f"unroll must be >= 1, got {self.unroll}")


# --- small formatting helpers ---


def _esc(x: Any) -> str:
  return html.escape(str(x), quote=True)


def _num(x: Any) -> float:
  """A JSON number (NaN is written as the string "nan") as a float."""
  try:
    return float(x)
  except (TypeError, ValueError):
    return math.nan


def _fmt(x: Any, spec: str = ".2f") -> str:
  v = _num(x)
  return "n/a" if not math.isfinite(v) else format(v, spec)


def _ci(ci: Sequence[Any] | None, spec: str = ".2f") -> str:
  if not ci:
    return ""
  return f"[{_fmt(ci[0], spec)}, {_fmt(ci[1], spec)}]"


def wilson_ci(rate: float, n: int, z: float = 1.959964) -> tuple[float, float]:
  """The Wilson score interval of a binomial proportion (95 % by default)."""
  if n <= 0:
    return (math.nan, math.nan)
  p = min(max(float(rate), 0.0), 1.0)
  centre = (p + z * z / (2 * n)) / (1 + z * z / n)
  half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
  return (max(0.0, centre - half), min(1.0, centre + half))


def data_uri(path: Path, mime: str) -> str:
  return f"data:{mime};base64,{base64.b64encode(Path(path).read_bytes()).decode('ascii')}"


def _inline_md(text: str) -> str:
  out = _esc(text)
  out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
  return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)


def markdown_html(text: str) -> str:
  """The markdown the pipeline writes (headings, paragraphs, lists, pipe tables) as HTML."""
  out: list[str] = []
  lines = text.splitlines()
  i = 0
  while i < len(lines):
    line = lines[i].rstrip()
    if not line.strip():
      i += 1
    elif line.startswith("#"):
      level = min(6, len(line) - len(line.lstrip("#")) + 2)  # the page's own h1/h2 come first
      out.append(f"<h{level}>{_inline_md(line.lstrip('#').strip())}</h{level}>")
      i += 1
    elif line.startswith("|"):
      rows = []
      while i < len(lines) and lines[i].startswith("|"):
        cells = [c.strip() for c in lines[i].strip().strip("|").split("|")]
        if not all(re.fullmatch(r":?-+:?", c) for c in cells if c) or not any(cells):
          rows.append(cells)
        i += 1
      head, body = rows[0], rows[1:]
      out.append(
        '<table class="md"><thead><tr>'
        + "".join(f"<th>{_inline_md(c)}</th>" for c in head)
        + "</tr></thead><tbody>"
        + "".join("<tr>" + "".join(f"<td>{_inline_md(c)}</td>" for c in r) + "</tr>" for r in body)
        + "</tbody></table>"
      )
    elif line.lstrip().startswith(("- ", "* ")):
      items = []
      while i < len(lines) and lines[i].lstrip().startswith(("- ", "* ")):
        items.append(f"<li>{_inline_md(lines[i].lstrip()[2:])}</li>")
        i += 1
      out.append("<ul>" + "".join(items) + "</ul>")
    else:
      para = []
      while i < len(lines) and lines[i].strip() and not lines[i].startswith(("#", "|", "- ")):
        para.append(lines[i].strip())
        i += 1
      out.append(f"<p>{_inline_md(' '.join(para))}</p>")
  return "\n".join(out)


# --- the causal graph as SVG ---


def graph_svg(sub: dict[str, Any], run_id: str = "run") -> str:
  """An inline SVG of an `explain.subgraph`: inputs (s_t, a_t) on the left, outputs (s_t+1, r_t) on
  the right, one curve per edge (width and opacity = normalised NCM edge weight). Every edge is a
  `<g class="edge">` whose `<title>` names source, target, groups and weight."""
  sources = [e["source"] for e in sub["edges"]]
  targets = [e["target"] for e in sub["edges"]]
  group = {n["name"]: n["group"] for n in sub["nodes"]}
  order = {"state": 0, "action": 1, "reward": 2}
  node_order = [n["name"] for n in sub["nodes"]]
  left = sorted(
    dict.fromkeys(sources), key=lambda n: (order[group[n]], node_order.index(n))
  )  # s_t then a_t
  right = sorted(dict.fromkeys(targets), key=lambda n: (order[group[n]], node_order.index(n)))
  row, top, label_w = 17, 34, 170
  width = 760
  height = top + row * max(len(left), len(right), 1) + 16
  xl, xr = label_w, width - label_w
  pos = {("L", n): (xl, top + row * k) for k, n in enumerate(left)}
  pos.update({("R", n): (xr, top + row * k) for k, n in enumerate(right)})
  parts = [
    f'<svg class="causal-graph" id="graph-{_esc(run_id)}" xmlns="http://www.w3.org/2000/svg" '
    f'viewBox="0 0 {width} {height}" width="100%" role="img" '
    f'aria-label="causal subgraph, {len(sub["edges"])} edges">',
    f'<text x="{xl}" y="16" text-anchor="end" class="head">s(t), a(t)</text>',
    f'<text x="{xr}" y="16" class="head">s(t+1), r(t)</text>',
  ]
  for e in sorted(sub["edges"], key=lambda e: e["weight"]):  # strongest drawn last, on top
    (x0, y0), (x1, y1) = pos[("L", e["source"])], pos[("R", e["target"])]
    xm = (x0 + x1) / 2
    d = f"M{x0 + 5},{y0} C{xm},{y0} {xm},{y1} {x1 - 5},{y1}"
    w = float(e["weight"])
    sg, tg = group[e["source"]], group[e["target"]]
    title = (
      f"{e['source']} ({sg}) \u2192 {e['target']} ({tg}): NCM edge weight {w:.3f}"
      f" (normalised per output), discovery score {_num(e.get('score')):.3f}"
    )
    parts.append(
      f'<g class="edge" data-source="{_esc(e["source"])}" data-target="{_esc(e["target"])}" '
      f'data-weight="{w:.4f}"><title>{_esc(title)}</title>'
      f'<path class="hit" d="{d}"/>'
      f'<path class="line" d="{d}" stroke="{GROUP_COLOURS[sg]}" '
      f'stroke-width="{0.6 + 3.4 * w:.2f}" stroke-opacity="{0.25 + 0.65 * w:.2f}"/></g>'
    )
  for side, names in (("L", left), ("R", right)):
    for n in names:
      x, y = pos[(side, n)]
      g = group[n]
      anchor, dx = ("end", -9) if side == "L" else ("start", 9)
      edges = [e for e in sub["edges"] if n in (e["source"], e["target"])]
      title = f"{n} ({g}, {'input' if side == 'L' else 'output'}): {len(edges)} edges"
      parts.append(
        f'<g class="node" data-name="{_esc(n)}"><title>{_esc(title)}</title>'
        f'<circle cx="{x}" cy="{y}" r="4.5" fill="{GROUP_COLOURS[g]}"/>'
        f'<text x="{x + dx}" y="{y + 4}" text-anchor="{anchor}">{_esc(n)}</text></g>'
      )
  legend_y = height - 4
  for k, (g, c) in enumerate(GROUP_COLOURS.items()):
    parts.append(
      f'<circle cx="{width / 2 - 110 + 80 * k}" cy="{legend_y - 4}" r="4" fill="{c}"/>'
      f'<text x="{width / 2 - 102 + 80 * k}" y="{legend_y}" class="legend">{g}</text>'
    )
  parts.append("</svg>")
  return "\n".join(parts)


# --- one run ---


def _load_subgraph(run, threshold: float) -> dict[str, Any]:
  from c2net_jax import explain
  from c2net_jax.ncm import FittedNCM

  fitted = FittedNCM.load(run.ncm())
  return explain.subgraph(fitted.graph, fitted.edge_weights, threshold)


def _explanation(run, config: ReportConfig) -> dict[str, Any] | None:
  """{"text", "source", "paths_svg"} of one explained decision, or None when not asked for."""
  d = run.root / "explain"
  if (d / "explanation.md").is_file():
    svg = d / "causal_paths.svg"
    return {
      "text": (d / "explanation.md").read_text(),
      "source": "RUN/explain/ (written by c2net explain)",
      "paths_svg": svg if svg.is_file() else None,
    }
  if not config.explain:
    return None
  import jax

  import envs
  from c2net_jax import explain
  from c2net_jax.policy import load_policy

  ex, policy_dir = explain.load(run.root)
  if not (Path(policy_dir) / "spec.json").is_file():
    raise ValueError(
      f"the run's policy {policy_dir} (summary.json config.policy) is not a train run here; "
      "run from the directory the pipeline ran in, or leave the explanation out (--no-explain)"
    )
  env = envs.make(ex.spec.name)
  policy_fn, params, _ = load_policy(policy_dir, expect_spec=env.spec)
  step, note = config.explain_step, ""
  try:
    obs = explain.state_at(
      env, policy_fn, params, config.explain_seed, config.explain_episode, step
    )
  except ValueError as e:  # the episode ended first: explain its initial state
    step, note = 0, f" ({e}; its initial state is explained)"
    obs = explain.state_at(env, policy_fn, params, config.explain_seed, config.explain_episode, 0)
  raw = np.asarray(policy_fn(params, obs, jax.random.PRNGKey(0)))
  dec = explain.decision(ex, obs, raw)
  paths = explain.action_paths(ex.graph, ex.fitted.edge_weights, config.unroll, config.threshold)
  con = explain.contrast(ex, obs, np.asarray(dec["corrected_action"], np.float32), raw, paths)
  with tempfile.TemporaryDirectory() as tmp:
    written = explain.draw_paths(paths, Path(tmp) / "causal_paths") if paths else []
    svg_bytes = next((p.read_bytes() for p in written if p.suffix == ".svg"), None)
  header = (
    f"Episode {config.explain_episode} (reset seed {config.explain_seed}), step {step}{note}.\n\n"
  )
  return {
    "text": header + explain.text(dec, con),
    "source": "computed for this page (c2net_jax.explain)",
    "paths_svg": svg_bytes,
  }


def _videos(run, out_dir: Path, config: ReportConfig) -> list[dict[str, Any]]:
  """The videos `c2net video` wrote to RUN/video/, each with its src (a data URI or a relative path)."""
  from c2net_jax import storage

  found = []
  for meta in sorted((run.root / "video").glob("*.json")):
    rec = storage.read_json(meta)
    files = rec.get("files", {})
    for kind, mime in (("mp4", "video/mp4"), ("gif", "image/gif")):
      path = meta.parent / files[kind] if kind in files else None
      if path is not None and path.is_file():
        if path.stat().st_size <= config.inline_video_bytes:
          src = data_uri(path, mime)
        else:
          src = Path(os.path.relpath(path.resolve(), out_dir.resolve())).as_posix()
        found.append({"kind": kind, "src": src, "record": rec, "file": path.name})
        break  # one element per video: the MP4, else the GIF
  return found


def _stat_row(label: str, s: dict[str, Any], spec: str = ".2f") -> str:
  p = _num(s.get("paired_p"))
  return (
    f"<tr><th>{_esc(label)}</th>"
    f"<td>{_fmt(s['baseline_mean'], spec)} <span class='ci'>{_ci(s.get('baseline_ci'), spec)}</span></td>"
    f"<td>{_fmt(s['treated_mean'], spec)} <span class='ci'>{_ci(s.get('treated_ci'), spec)}</span></td>"
    f"<td>{_fmt(s['diff_mean'], '+' + spec)} <span class='ci'>{_ci(s.get('diff_ci'), spec)}</span></td>"
    f"<td>{_fmt(s.get('pct_change'), '+.1f')} %</td>"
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
      f"<td>{_fmt(fr['baseline'], '.3f')} <span class='ci'>[{lo_b:.3f}, {hi_b:.3f}]</span></td>"
      f"<td>{_fmt(fr['treated'], '.3f')} <span class='ci'>[{lo_t:.3f}, {hi_t:.3f}]</span></td>"
      f"<td>{_num(fr['treated']) - _num(fr['baseline']):+.3f}</td><td></td><td></td></tr>"
    )
  el = h.get("episode_length")
  if el is not None:
    rows.append(
      f"<tr><th>mean episode length</th><td>{_fmt(el['baseline'], '.1f')}</td>"
      f"<td>{_fmt(el['treated'], '.1f')}</td><td></td><td></td><td></td></tr>"
    )
  return (
    f'<table class="summary"><caption>Held-out seeds, {n} paired episodes per arm; 95 % CIs in '
    "brackets</caption><thead><tr><th>metric</th><th>uncorrected</th><th>corrected</th>"
    "<th>difference</th><th>change</th><th>paired p</th></tr></thead><tbody>"
    + "".join(rows)
    + "</tbody></table>"
  )


def _choice_sentence(summary: dict[str, Any]) -> str:
  c, arm, r = summary["chosen"], summary["heldout_arm"], summary["heldout"]["return"]
  if c["correction_helps_on_validation"]:
    chosen = f"lambda = {c['lam']:g}, tau = {c['tau']:g} chosen on validation seeds"
  else:
    chosen = (
      "no (lambda, tau) beat the uncorrected policy on validation seeds, so lambda = 0 is chosen; "
      f"shown: the best validation arm lambda = {arm['lam']:g}, tau = {arm['tau']:g}, not chosen"
    )
  p = _num(r["paired_p"])
  sig = "significant" if p < 0.05 else "not significant"
  return (
    f"{chosen}. Held-out return {_fmt(r['baseline_mean'])} \u2192 {_fmt(r['treated_mean'])} "
    f"({_fmt(r['pct_change'], '+.1f')} %, 95 % CI of the difference {_ci(r['diff_ci'])}, "
    f"paired p = {p:.3g}: {sig})."
  )


def _weights_table(summary: dict[str, Any]) -> str:
  pw = summary.get("precomputed_weights")
  if not pw:
    return ""
  gains = summary["heldout"].get("actions", {}).get("mean_gain", {})
  head = "".join(f"<th>{_esc(r)}</th>" for r in pw["rewards"]) + (
    "<th>mean gain</th>" if gains else ""
  )
  body = "".join(
    f"<tr><th>{_esc(a)}</th>"
    + "".join(f"<td>{_fmt(v, '+.4g')}</td>" for v in row)
    + (f"<td>{_fmt(gains.get(a), '.3f')}</td>" if gains else "")
    + "</tr>"
    for a, row in zip(pw["actions"], pw["W"])
  )
  return (
    '<table class="weights"><caption>Causal weights W[action, reward] the correction used '
    "(precomputed) and each action's mean gain on held-out seeds</caption><thead><tr><th></th>"
    + head
    + f"</tr></thead><tbody>{body}</tbody></table>"
  )


def _grid_table(summary: dict[str, Any]) -> str:
  grid = summary.get("grid") or []
  if not grid:
    return ""
  rows = "".join(
    f"<tr><td>{g['lam']:g}</td><td>{g['tau']:g}</td><td>{_fmt(g.get('val_mean'))}</td>"
    f"<td>{_fmt(g.get('val_pct_change'), '+.2f')}</td><td>{_fmt(g.get('val_paired_p'), '.3g')}</td>"
    f"<td>{_fmt(g.get('heldout_mean'))}</td></tr>"
    for g in grid
  )
  return (
    "<details><summary>Every (lambda, tau) of the sweep</summary><table class='grid'><thead><tr>"
    "<th>lambda</th><th>tau</th><th>validation mean</th><th>validation change %</th>"
    "<th>validation paired p</th><th>held-out mean</th></tr></thead>"
    f"<tbody>{rows}</tbody></table></details>"
  )


def _controls(run, summary: dict[str, Any]) -> str:
  if "controls" in summary:
    from c2net_jax import controls

    return markdown_html(controls.markdown(summary))
  md = run.root / "controls" / "summary.md"
  if md.is_file():
    text = md.read_text()
    start = text.find("## Placebo controls")
    if start >= 0:
      section = text[start:]
      return (
        markdown_html(section)
        + "<p class='note'>From RUN/controls/summary.md, a separate sweep with controls "
        "(its own episodes; see its command).</p>"
      )
  return ""


def _video_html(videos: list[dict[str, Any]]) -> str:
  parts = []
  for v in videos:
    rec = v["record"]
    ret, fell = rec.get("return", {}), rec.get("fall_step", {})
    falls = ", ".join(f"{k} fell at step {s}" for k, s in fell.items() if s is not None)
    cap = (
      f"Episode {rec.get('episode')}, {rec.get('steps')} steps: return "
      f"{_fmt(ret.get('uncorrected'))} uncorrected, {_fmt(ret.get('corrected'))} corrected"
      + (f"; {falls}" if falls else "")
      + f" ({v['file']})."
    )
    if v["kind"] == "mp4":
      media = (
        f'<video class="run-video" controls loop muted playsinline preload="auto" '
        f'src="{_esc(v["src"])}"></video>'
      )
    else:
      media = f'<img class="run-video" alt="{_esc(cap)}" src="{_esc(v["src"])}">'
    parts.append(f"<figure>{media}<figcaption>{_esc(cap)}</figcaption></figure>")
  return "\n".join(parts)


def run_section(run_dir: str | Path, out_dir: Path, config: ReportConfig, index: int = 0) -> dict:
  """One run's parts of the page: {"title", "summary", "html"}."""
  from c2net_jax.pipeline import RunDir

  run = RunDir(run_dir)
  summary = run.summary()
  c = summary["config"]
  title = f"{c['env']} / {c['algo']} ({c.get('preset', '')})"
  ev = c.get("eval", {})
  facts = {
    "run": str(run.root),
    "policy": c.get("policy") or "trained by the pipeline",
    "policy mode": summary.get("policy_mode", ev.get("policy_mode", "deterministic")),
    "correction": (
      f"mode {ev.get('mode')}, weighting {ev.get('weighting')}, reward {ev.get('reward')}, "
      f"variant {ev.get('variant', 'gain')}"
    ),
    "graph edges": summary.get("graph_edges"),
    "device": summary.get("device"),
    "baseline deterministic return": _fmt(summary.get("baseline_final_return")),
  }
  sub = _load_subgraph(run, config.threshold)
  ex = _explanation(run, config)
  videos = _videos(run, out_dir, config)
  parts = [
    f'<section class="run" id="run-{index}">',
    f"<h2>{_esc(title)}</h2>",
    f'<p class="headline">{_esc(_choice_sentence(summary))}</p>',
    summary_table(summary),
    _weights_table(summary),
    "<dl class='facts'>"
    + "".join(f"<dt>{_esc(k)}</dt><dd>{_esc(v)}</dd>" for k, v in facts.items())
    + "</dl>",
  ]
  if videos:
    parts += ["<h3>Uncorrected vs corrected, same initial state</h3>", _video_html(videos)]
  parts += [
    "<h3>Explanatory causal subgraph</h3>",
    f"<p class='note'>{len(sub['edges'])} edges with normalised NCM edge weight above "
    f"{config.threshold:g}; hover an edge for its variables and weight, a variable for its edges.</p>",
    graph_svg(sub, str(index)),
  ]
  if ex is not None:
    parts += [
      "<h3>One decision explained</h3>",
      f"<p class='note'>Source: {_esc(ex['source'])}.</p>",
      f'<div class="explanation">{markdown_html(ex["text"])}</div>',
    ]
    svg = ex["paths_svg"]
    if svg is not None:
      raw = svg if isinstance(svg, bytes) else Path(svg).read_bytes()
      uri = "data:image/svg+xml;base64," + base64.b64encode(raw).decode("ascii")
      parts.append(
        f'<figure><img class="figure paths" alt="causal paths" src="{uri}">'
        "<figcaption>Strongest causal paths from actions to rewards</figcaption></figure>"
      )
  figures = [
    f'<figure><img class="figure" data-name="{name}" alt="{_esc(caption)}" '
    f'src="{data_uri(run.root / name, "image/png")}"><figcaption>{_esc(caption)}</figcaption></figure>'
    for name, caption in FIGURES
    if (run.root / name).is_file()
  ]
  if figures:
    parts += ["<h3>Figures</h3>", '<div class="figures">' + "\n".join(figures) + "</div>"]
  controls_html = _controls(run, summary)
  if controls_html:
    parts.append(f'<div class="controls">{controls_html}</div>')
  parts.append(_grid_table(summary))
  parts.append("</section>")
  return {"title": title, "summary": summary, "html": "\n".join(parts)}


def _comparison(sections: list[dict[str, Any]]) -> str:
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
      f"<tr><td><a href='#run-{k}'>{_esc(s['title'])}</a></td><td>{_esc(choice)}</td>"
      f"<td>{int(r['n'])}</td><td>{_fmt(r['baseline_mean'])} <span class='ci'>{_ci(r['baseline_ci'])}</span></td>"
      f"<td>{_fmt(r['treated_mean'])} <span class='ci'>{_ci(r['treated_ci'])}</span></td>"
      f"<td>{_fmt(r['pct_change'], '+.1f')} % <span class='ci'>{_ci(r['diff_ci'])}</span></td>"
      f"<td>{_fmt(r['paired_p'], '.3g')}</td>"
      f"<td>{_fmt(fr.get('baseline'), '.3f')} / {_fmt(fr.get('treated'), '.3f')}</td></tr>"
    )
  return (
    '<table class="comparison"><caption>Runs compared (held-out seeds; 95 % CIs)</caption><thead><tr>'
    "<th>run</th><th>chosen (lambda, tau)</th><th>episodes</th><th>uncorrected</th>"
    "<th>corrected</th><th>change [CI of diff]</th><th>paired p</th><th>falls unc. / corr.</th>"
    "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>"
  )


_CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:0 auto;padding:16px 24px;
max-width:1400px;color:#222;background:#fff}
h1{font-size:22px;margin:4px 0 8px}h2{font-size:19px;border-bottom:1px solid #ddd;padding-bottom:3px}
h3{font-size:16px;margin-top:22px}
.runs{display:grid;gap:28px}.run{min-width:0}
table{border-collapse:collapse;margin:8px 0;font-size:13px}
th,td{border:1px solid #ddd;padding:3px 7px;text-align:right;vertical-align:top}
th:first-child,td:first-child{text-align:left}thead th{background:#f3f3f3}
caption{caption-side:top;text-align:left;color:#555;padding:2px 0}
.ci{color:#777;font-size:12px;white-space:nowrap}.note{color:#555;font-size:13px}
.headline{font-size:15px;background:#f6f8fa;border-left:4px solid #4c72b0;padding:6px 10px}
dl.facts{display:grid;grid-template-columns:max-content 1fr;gap:2px 12px;font-size:13px}
dl.facts dt{color:#555}dl.facts dd{margin:0;overflow-wrap:anywhere}
figure{margin:10px 0}figure img,figure video{max-width:100%;height:auto;border:1px solid #eee}
figcaption{color:#555;font-size:12px}
.figures{display:grid;grid-template-columns:repeat(auto-fill,minmax(380px,1fr));gap:4px 14px}
svg.causal-graph{max-width:900px;font-size:11px;border:1px solid #eee;background:#fcfcfc}
svg.causal-graph .head{font-weight:bold;font-size:12px}svg.causal-graph .legend{font-size:11px}
.edge .line{fill:none}.edge .hit{fill:none;stroke:transparent;stroke-width:8px}
.edge:hover .line,.edge.hl .line{stroke:#d62728;stroke-opacity:1}
svg.focus .edge:not(.hl){opacity:.12}.node{cursor:default}.node:hover text{font-weight:bold}
.explanation{font-size:13px;background:#fafafa;border:1px solid #eee;padding:4px 12px}
code{font-size:12px;background:#f3f3f3;padding:0 3px}
"""

_JS = """
document.querySelectorAll('svg.causal-graph').forEach(function (svg) {
  var edges = svg.querySelectorAll('.edge');
  svg.querySelectorAll('.node').forEach(function (node) {
    var name = node.getAttribute('data-name');
    node.addEventListener('mouseenter', function () {
      edges.forEach(function (e) {
        if (e.getAttribute('data-source') === name || e.getAttribute('data-target') === name) {
          e.classList.add('hl');
        }
      });
      svg.classList.add('focus');
    });
    node.addEventListener('mouseleave', function () {
      edges.forEach(function (e) { e.classList.remove('hl'); });
      svg.classList.remove('focus');
    });
  });
});
"""


def build(
  run_dirs: Sequence[str | Path], out: str | Path, config: ReportConfig = ReportConfig()
) -> str:
  """The page for `run_dirs` (its relative links are relative to `out`'s directory)."""
  if not run_dirs:
    raise ValueError("report: give at least one finished pipeline run directory")
  out_dir = Path(out).parent
  sections = [run_section(r, out_dir, config, k) for k, r in enumerate(run_dirs)]
  title = config.title or "C2-Net report: " + ", ".join(s["title"] for s in sections)
  cols = len(sections)
  body = [
    f"<h1>{_esc(title)}</h1>",
    "<p class='note'>Corrected vs uncorrected policy on paired episodes: (lambda, tau) chosen on "
    "validation seeds, reported on held-out seeds.</p>",
  ]
  if cols > 1:
    body.append(_comparison(sections))
  body.append(
    f'<div class="runs" style="grid-template-columns:repeat({cols},minmax(0,1fr))">'
    + "\n".join(s["html"] for s in sections)
    + "</div>"
  )
  return (
    "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
    "<meta name='viewport' content='width=device-width,initial-scale=1'>"
    f"<title>{_esc(title)}</title><style>{_CSS}</style></head><body>\n"
    + "\n".join(body)
    + f"\n<script>{_JS}</script>\n</body></html>\n"
  )


def write(
  run_dirs: Sequence[str | Path],
  out: str | Path | None = None,
  config: ReportConfig = ReportConfig(),
) -> Path:
  """Writes the page to `out` (default RUN/report.html for one run; required for several)."""
  from c2net_jax import storage

  if out is None:
    if len(run_dirs) != 1:
      raise ValueError("report: give --out FILE when reporting several runs")
    out = Path(run_dirs[0]) / "report.html"
  out = Path(out)
  if out.is_dir():
    raise ValueError(f"--out {out} is a directory; give a file path such as {out / 'report.html'}")
  return storage.write_text(out, build(run_dirs, out, config))
