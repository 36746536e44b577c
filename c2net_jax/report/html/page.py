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

import jinja2

from c2net_jax.report import explain
from c2net_jax.report.html.format import data_uri, esc, fmt, markdown_html
from c2net_jax.report.html.graph import graph_svg
from c2net_jax.report.markdown import controls_markdown
from c2net_jax.report.html.tables import (
  choice_sentence,
  comparison_table,
  grid_table,
  summary_table,
  weights_table,
)

# The page's templates (templates/, package data): the page, one run's section, its style and script.
_TEMPLATES = jinja2.Environment(
  loader=jinja2.FileSystemLoader(Path(__file__).parent / "templates"),
  autoescape=False,  # every value is escaped where it is used, with `format.esc`
  trim_blocks=True,
  keep_trailing_newline=True,
  undefined=jinja2.StrictUndefined,
)
_TEMPLATES.filters["esc"] = esc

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
        found.append({"kind": kind, "src": src, "caption": _caption(rec, path.name)})
        break  # one element per video: the MP4, else the GIF
  return found


def _caption(rec: dict[str, Any], file: str) -> str:
  """A video's caption: its episode, steps, both returns and the falls, from its record."""
  ret, fell = rec.get("return", {}), rec.get("fall_step", {})
  falls = ", ".join(f"{k} fell at step {s}" for k, s in fell.items() if s is not None)
  return (
    f"Episode {rec.get('episode')}, {rec.get('steps')} steps: return "
    f"{fmt(ret.get('uncorrected'))} uncorrected, {fmt(ret.get('corrected'))} corrected"
    + (f"; {falls}" if falls else "")
    + f" ({file})."
  )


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
  if ex is not None:
    svg = ex["paths_svg"]
    raw = svg if svg is None or isinstance(svg, bytes) else Path(svg).read_bytes()
    ex = {
      "source": ex["source"],
      "html": markdown_html(ex["text"]),
      "paths_uri": None
      if raw is None
      else "data:image/svg+xml;base64," + base64.b64encode(raw).decode("ascii"),
    }
  html = _TEMPLATES.get_template("run.html").render(
    index=index,
    title=title,
    headline=choice_sentence(summary),
    summary_table=summary_table(summary),
    weights_table=weights_table(summary),
    facts=facts,
    videos=_videos(run, out_dir, config),
    edges=len(sub["edges"]),
    threshold=f"{config.threshold:g}",
    graph=graph_svg(sub, str(index)),
    explanation=ex,
    figures=[
      {"name": name, "caption": caption, "src": data_uri(run.root / name, "image/png")}
      for name, caption in FIGURES
      if (run.root / name).is_file()
    ],
    controls=_controls(run, summary),
    grid_table=grid_table(summary),
  )
  return {"title": title, "summary": summary, "html": html.rstrip("\n")}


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
  comparison = comparison_table(sections) if len(sections) > 1 else None
  return _TEMPLATES.get_template("page.html").render(
    title=title, comparison=comparison, sections=sections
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
