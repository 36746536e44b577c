"""HTML text for the report page: escaping, number and confidence-interval formatting, Wilson
intervals (scipy's), data URIs and the small markdown subset the pipeline writes."""

from __future__ import annotations

import base64
import html
import math
import re
from pathlib import Path
from typing import Any, Sequence

from scipy.stats import binomtest


def esc(x: Any) -> str:
  """`x` as text escaped for HTML content and attribute values."""
  return html.escape(str(x), quote=True)


def num(x: Any) -> float:
  """A JSON number (NaN is written as the string "nan") as a float."""
  try:
    return float(x)
  except (TypeError, ValueError):
    return math.nan


def fmt(x: Any, spec: str = ".2f") -> str:
  """`x` formatted with `spec`, or "n/a" when it is not a finite number."""
  v = num(x)
  return "n/a" if not math.isfinite(v) else format(v, spec)


def fmt_ci(ci: Sequence[Any] | None, spec: str = ".2f") -> str:
  """A confidence interval [lo, hi] as "[lo, hi]" (empty when there is none)."""
  if not ci:
    return ""
  return f"[{fmt(ci[0], spec)}, {fmt(ci[1], spec)}]"


def wilson_ci(rate: float, n: int, confidence: float = 0.95) -> tuple[float, float]:
  """The Wilson score interval of a proportion `rate` of `n` trials (`scipy.stats.binomtest`)."""
  if n <= 0:
    return (math.nan, math.nan)
  k = round(min(max(float(rate), 0.0), 1.0) * n)
  ci = binomtest(k, n).proportion_ci(confidence, method="wilson")
  return (float(ci.low), float(ci.high))


def data_uri(path: Path, mime: str) -> str:
  """The file at `path` as a base64 data URI of type `mime`."""
  return f"data:{mime};base64,{base64.b64encode(Path(path).read_bytes()).decode('ascii')}"


def _inline_md(text: str) -> str:
  out = esc(text)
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
