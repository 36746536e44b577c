"""A self-contained HTML report of one or several finished pipeline runs.

One page, readable offline: figures are inlined as base64 data URIs, the causal graph is inline SVG
(each edge's `<title>` names its variables and weight, shown on hover; hovering a variable
highlights its edges), styles and the one small script are in the page, and nothing is fetched from
the network. Per run: the held-out result with 95 % CIs (return, reward components, short windows,
fall rates, episode lengths, action gains), the chosen (lambda, tau), the controls section if the
run has one, the pipeline's figures, the explanatory causal subgraph, an explanation of one
decision (RUN/explain/ when `c2net explain` wrote it, else the one the caller gives, which
`explain.page_explanation` computes) and the videos that `c2net video` wrote to RUN/video/ (inline up
to `ReportConfig.inline_video_bytes`, else linked by a path relative to the page). Several runs are
laid out side by side after one comparison table. The page only reads and lays out: nothing here
rolls a policy out.

The parts are built by `format` (text), `tables` (tables) and `graph` (the SVG graph).
"""

from __future__ import annotations

import base64
import dataclasses
import os
from pathlib import Path
from typing import Any, Sequence


from c2net_jax.report import explain
from c2net_jax.report.html.format import data_uri, esc, fmt, markdown_html
from c2net_jax.report.html.format import wilson_ci as wilson_ci
from c2net_jax.report.html.graph import GRAPH_SCRIPT, graph_svg
from c2net_jax.report.markdown import controls_markdown
from c2net_jax.report.html.tables import (
  choice_sentence,
  comparison_table,
  grid_table,
  summary_table,
  weights_table,
)

# The figures the pipeline's report stage writes, in page order.
FIGURES = (
  ("reward_curves.png", "Reward per step, corrected vs uncorrected"),
  ("raw_vs_corrected.png", "Held-out return, uncorrected vs corrected"),
  ("lambda_tau_heatmap.png", "The lambda x tau sweep"),
  ("forward_displacement.png", "Forward displacement"),
  ("fall_times.png", "Fall times"),
  ("causal_graph.png", "Discovered causal graph (all edges)"),
)


@dataclasses.dataclass(frozen=True)
class ReportConfig:
  """What the page shows.

  `threshold`: the subgraph keeps edges above this normalised NCM edge weight.
  `inline_video_bytes`: larger videos are linked, not inlined. `title`: the page's, else one naming
  the runs."""

  threshold: float = 0.1
  inline_video_bytes: int = 16 * 2**20
  title: str | None = None

  def __post_init__(self):
    if not 0.0 <= self.threshold < 1.0:
      raise ValueError(f"threshold must be in [0, 1), got {self.threshold}")
    if self.inline_video_bytes < 0:
      raise ValueError(f"inline_video_bytes must be >= 0, got {self.inline_video_bytes}")


# --- one run ---


def _load_subgraph(run, threshold: float) -> dict[str, Any]:
  from c2net_jax.ncm import FittedNCM

  fitted = FittedNCM.load(run.ncm())
  return explain.subgraph(fitted.graph, fitted.edge_weights, threshold)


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


def _controls(run, summary: dict[str, Any]) -> str:
  if "controls" in summary:
    return markdown_html(controls_markdown(summary))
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
      f"{fmt(ret.get('uncorrected'))} uncorrected, {fmt(ret.get('corrected'))} corrected"
      + (f"; {falls}" if falls else "")
      + f" ({v['file']})."
    )
    if v["kind"] == "mp4":
      media = (
        f'<video class="run-video" controls loop muted playsinline preload="auto" '
        f'src="{esc(v["src"])}"></video>'
      )
    else:
      media = f'<img class="run-video" alt="{esc(cap)}" src="{esc(v["src"])}">'
    parts.append(f"<figure>{media}<figcaption>{esc(cap)}</figcaption></figure>")
  return "\n".join(parts)


def run_section(
  run_dir: str | Path,
  out_dir: Path,
  config: ReportConfig,
  index: int = 0,
  explanation: dict[str, Any] | None = None,
) -> dict:
  """One run's parts of the page: {"title", "summary", "html"}. `explanation`: one decision
  explained ({"text", "source", "paths_svg"}, as `explain.page_explanation` gives it), shown when
  the run has no RUN/explain/ of its own."""
  from c2net_jax.run_dir import RunDir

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
    "baseline deterministic return": fmt(summary.get("baseline_final_return")),
  }
  sub = _load_subgraph(run, config.threshold)
  ex = explain.written(run.root) or explanation
  videos = _videos(run, out_dir, config)
  parts = [
    f'<section class="run" id="run-{index}">',
    f"<h2>{esc(title)}</h2>",
    f'<p class="headline">{esc(choice_sentence(summary))}</p>',
    summary_table(summary),
    weights_table(summary),
    "<dl class='facts'>"
    + "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in facts.items())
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
      f"<p class='note'>Source: {esc(ex['source'])}.</p>",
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
    f'<figure><img class="figure" data-name="{name}" alt="{esc(caption)}" '
    f'src="{data_uri(run.root / name, "image/png")}"><figcaption>{esc(caption)}</figcaption></figure>'
    for name, caption in FIGURES
    if (run.root / name).is_file()
  ]
  if figures:
    parts += ["<h3>Figures</h3>", '<div class="figures">' + "\n".join(figures) + "</div>"]
  controls_html = _controls(run, summary)
  if controls_html:
    parts.append(f'<div class="controls">{controls_html}</div>')
  parts.append(grid_table(summary))
  parts.append("</section>")
  return {"title": title, "summary": summary, "html": "\n".join(parts)}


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


def build(
  run_dirs: Sequence[str | Path],
  out: str | Path,
  config: ReportConfig = ReportConfig(),
  explanations: Sequence[dict[str, Any] | None] | None = None,
) -> str:
  """The page for `run_dirs` (its relative links are relative to `out`'s directory), with each
  run's `explanations` entry where it has no RUN/explain/ (see `run_section`)."""
  if not run_dirs:
    raise ValueError("report: give at least one finished pipeline run directory")
  explanations = list(explanations) if explanations is not None else [None] * len(run_dirs)
  if len(explanations) != len(run_dirs):
    raise ValueError(f"{len(explanations)} explanations for {len(run_dirs)} runs")
  out_dir = Path(out).parent
  sections = [
    run_section(r, out_dir, config, k, ex) for k, (r, ex) in enumerate(zip(run_dirs, explanations))
  ]
  title = config.title or "C2-Net report: " + ", ".join(s["title"] for s in sections)
  cols = len(sections)
  body = [
    f"<h1>{esc(title)}</h1>",
    "<p class='note'>Corrected vs uncorrected policy on paired episodes: (lambda, tau) chosen on "
    "validation seeds, reported on held-out seeds.</p>",
  ]
  if cols > 1:
    body.append(comparison_table(sections))
  body.append(
    f'<div class="runs" style="grid-template-columns:repeat({cols},minmax(0,1fr))">'
    + "\n".join(s["html"] for s in sections)
    + "</div>"
  )
  return (
    "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
    "<meta name='viewport' content='width=device-width,initial-scale=1'>"
    f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>\n"
    + "\n".join(body)
    + f"\n<script>{GRAPH_SCRIPT}</script>\n</body></html>\n"
  )


def write(
  run_dirs: Sequence[str | Path],
  out: str | Path | None = None,
  config: ReportConfig = ReportConfig(),
  explanations: Sequence[dict[str, Any] | None] | None = None,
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
  return storage.write_text(out, build(run_dirs, out, config, explanations))
