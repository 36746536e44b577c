"""The package's import graph has no cycle: every module of c2net_jax can be read in an order where
what it imports comes first.

The graph is read from the source with `ast`, not by importing: every `import` and `from ... import`
of a c2net_jax module counts, at the top of a file or inside a function (an import deferred into a
function hides a cycle, it does not remove it), and importing `a.b.c` imports the packages `a.b` and
`a` first, so it also depends on their `__init__` files (a module's own packages excepted: they are
being imported already; an explicit import of one of them counts)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "c2net_jax"


def modules() -> dict[str, Path]:
  """Every module of the package by dotted name (a package by its own name)."""
  out = {}
  for path in PACKAGE.rglob("*.py"):
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
      parts.pop()
    out[".".join(parts)] = path
  return out


def _imported(node: ast.AST, name: str, is_package: bool, known: dict[str, Path]) -> set[str]:
  """The modules of the package that one import statement of module `name` reads."""
  if isinstance(node, ast.Import):
    targets = [a.name for a in node.names]
  elif isinstance(node, ast.ImportFrom):
    base = node.module or ""
    if node.level:
      here = name.split(".") if is_package else name.split(".")[:-1]
      here = here[: len(here) - node.level + 1]
      base = ".".join(here + ([node.module] if node.module else []))
    # `from pkg import mod` reads the submodule pkg.mod where there is one, else names of pkg.
    targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
  else:
    return set()
  out = set()
  for target in targets:
    if target in known and target != name:
      out.add(target)
    parts = target.split(".")
    for k in range(2, len(parts)):  # the packages above it are imported first
      prefix = ".".join(parts[:k])
      if prefix in known and prefix != name and not name.startswith(prefix + "."):
        out.add(prefix)
  return out


def import_graph() -> dict[str, set[str]]:
  known = modules()
  graph = {}
  for name, path in known.items():
    tree = ast.parse(path.read_text(), str(path))
    edges = set()
    for node in ast.walk(tree):
      edges |= _imported(node, name, path.name == "__init__.py", known)
    graph[name] = edges
  return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
  """Cycles covering every module that lies on one: in each strongly connected component of more
  than one module (Tarjan), a shortest cycle through each module no earlier cycle passed."""
  index, low, stack, on, out = {}, {}, [], set(), []

  def visit(v):
    index[v] = low[v] = len(index)
    stack.append(v)
    on.add(v)
    for w in sorted(graph[v]):
      if w not in index:
        visit(w)
        low[v] = min(low[v], low[w])
      elif w in on:
        low[v] = min(low[v], index[w])
    if low[v] == index[v]:
      component = []
      while True:
        w = stack.pop()
        on.discard(w)
        component.append(w)
        if w == v:
          break
      covered: set[str] = set()
      for start in sorted(component) if len(component) > 1 else []:
        if start not in covered:
          cycle = _cycle_in(graph, set(component), start)
          covered |= set(cycle)
          out.append(cycle)

  for v in sorted(graph):
    if v not in index:
      visit(v)
  return out


def _cycle_in(graph: dict[str, set[str]], component: set[str], start: str) -> list[str]:
  """A shortest cycle through `start` inside `component` (breadth-first)."""
  paths = {start: [start]}
  frontier = [start]
  while frontier:
    nxt = []
    for v in frontier:
      for w in sorted(graph[v] & component):
        if w == start:
          return paths[v] + [start]
        if w not in paths:
          paths[w] = paths[v] + [w]
          nxt.append(w)
    frontier = nxt
  raise AssertionError(f"no cycle through {start}")


def test_the_graph_is_read():
  graph = import_graph()
  assert "c2net_jax.cli" in graph and "c2net_jax.storage" in graph["c2net_jax.cli.outputs"]
  assert sum(map(len, graph.values())) > 100  # the edges are found, not an empty graph


def test_a_cycle_is_found():
  graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
  assert cycles(graph) == [["a", "b", "c", "a"]]
  assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
  found = cycles(import_graph())
  assert not found, "import cycles:\n" + "\n".join(" -> ".join(c) for c in found)
