"""The causal graph of the report page as inline SVG (the page's script, templates/graph.js,
highlights a variable's edges on hover)."""

from __future__ import annotations

from typing import Any

from c2net_jax.report.html.format import esc, num

GROUP_COLOURS = {"state": "#4c72b0", "action": "#dd8452", "reward": "#55a868"}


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
    f'<svg class="causal-graph" id="graph-{esc(run_id)}" xmlns="http://www.w3.org/2000/svg" '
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
      f" (normalised per output), discovery score {num(e.get('score')):.3f}"
    )
    parts.append(
      f'<g class="edge" data-source="{esc(e["source"])}" data-target="{esc(e["target"])}" '
      f'data-weight="{w:.4f}"><title>{esc(title)}</title>'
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
        f'<g class="node" data-name="{esc(n)}"><title>{esc(title)}</title>'
        f'<circle cx="{x}" cy="{y}" r="4.5" fill="{GROUP_COLOURS[g]}"/>'
        f'<text x="{x + dx}" y="{y + 4}" text-anchor="{anchor}">{esc(n)}</text></g>'
      )
  legend_y = height - 4
  for k, (g, c) in enumerate(GROUP_COLOURS.items()):
    parts.append(
      f'<circle cx="{width / 2 - 110 + 80 * k}" cy="{legend_y - 4}" r="4" fill="{c}"/>'
      f'<text x="{width / 2 - 102 + 80 * k}" y="{legend_y}" class="legend">{g}</text>'
    )
  parts.append("</svg>")
  return "\n".join(parts)
