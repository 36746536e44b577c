"""`CausalGraph`: the discovered structural causal model over one transition.

Inputs are the state s_t then the action a_t; outputs are the next state s_t+1 then the reward
components r_t (names as in `EnvSpec.input_names` / `output_names`). Edges only point from inputs to
outputs (time order), so the graph is a bipartite adjacency matrix. Chaining it over several steps
(output `next_x` of step t is input `x` of step t+1) gives the multi-step graph the NCM uses.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from c2net_jax import artifact, identity
from envs.spec import EnvSpec

KIND = "causal_graph"


@dataclasses.dataclass(frozen=True)
class CausalGraph:
  """Edges input j -> output i with an influence score in [0, 1] and a p-value.

  Attributes:
    input_names: s_t names then a_t names (len n_state + n_action).
    output_names: `next_`-prefixed s_t+1 names then reward names (len n_state + n_reward).
    n_state: number of state variables (inputs[:n_state] are states, inputs[n_state:] actions).
    adjacency: bool [n_inputs, n_outputs], True where the edge was kept.
    score: float [n_inputs, n_outputs] influence score in [0, 1] (see `discover` for its definition).
    pvalue: float [n_inputs, n_outputs] p-value of the conditional-independence test (1.0 = untested).
    meta: the test, alpha, threshold, sample count, excluded columns, ...; `env` and
      `spec_fingerprint`, the identity of the transitions it was discovered on
      (`c2net_jax.identity`; absent in graphs that predate it).
  """

  input_names: tuple[str, ...]
  output_names: tuple[str, ...]
  n_state: int
  adjacency: np.ndarray
  score: np.ndarray
  pvalue: np.ndarray
  meta: dict[str, Any] = dataclasses.field(default_factory=dict)

  def __post_init__(self):
    shape = (len(self.input_names), len(self.output_names))
    for name in ("adjacency", "score", "pvalue"):
      if np.shape(getattr(self, name)) != shape:
        raise ValueError(
          f"CausalGraph: {name} has shape {np.shape(getattr(self, name))}, expected {shape}"
        )
    if not 0 <= self.n_state <= min(shape):
      raise ValueError("CausalGraph: n_state out of range")

  # --- views -----------------------------------------------------------------------------------
  @property
  def n_action(self) -> int:
    return len(self.input_names) - self.n_state

  @property
  def n_reward(self) -> int:
    return len(self.output_names) - self.n_state

  @property
  def action_names(self) -> tuple[str, ...]:
    return self.input_names[self.n_state :]

  @property
  def reward_names(self) -> tuple[str, ...]:
    return self.output_names[self.n_state :]

  @property
  def num_edges(self) -> int:
    return int(np.sum(self.adjacency))

  def edges(self) -> list[tuple[str, str, float, float]]:
    """(input, output, score, p-value) of every kept edge, strongest first."""
    ji = np.argwhere(self.adjacency)
    out = [
      (self.input_names[j], self.output_names[i], float(self.score[j, i]), float(self.pvalue[j, i]))
      for j, i in ji
    ]
    return sorted(out, key=lambda e: -e[2])

  def parents(self, output: str) -> list[str]:
    i = self.output_names.index(output)
    return [self.input_names[j] for j in np.flatnonzero(self.adjacency[:, i])]

  def children(self, input_name: str) -> list[str]:
    j = self.input_names.index(input_name)
    return [self.output_names[i] for i in np.flatnonzero(self.adjacency[j])]

  @property
  def identity(self) -> dict[str, str]:
    """{"env", "spec_fingerprint"} of the data the graph is over ({} where none was recorded)."""
    return identity.record(self.meta)

  @classmethod
  def for_spec(cls, spec: EnvSpec, adjacency, score, pvalue, meta=None) -> "CausalGraph":
    """A graph over `spec`'s variables, recording `spec`'s identity in its meta."""
    return cls(
      spec.input_names,
      spec.output_names,
      spec.obs_size,
      np.asarray(adjacency, bool),
      np.asarray(score, np.float32),
      np.asarray(pvalue, np.float64),
      {**(meta or {}), **identity.of_spec(spec)},
    )

  # --- files -----------------------------------------------------------------------------------
  def to_artifact(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(arrays, meta) as `artifact.save` takes them: the three matrices (scores to 6 decimals,
    p-values to 6 significant digits, adjacency as 0/1), then the names, the edge list, `meta` and,
    at the top level, the env's identity."""
    arrays = {
      "adjacency": np.asarray(self.adjacency, np.int8),
      "score": np.round(np.asarray(self.score, np.float64), 6),
      "pvalue": np.asarray(
        [[float(f"{v:.6g}") for v in row] for row in np.asarray(self.pvalue, np.float64)],
        np.float64,
      ),
    }
    meta = {
      "input_names": list(self.input_names),
      "output_names": list(self.output_names),
      "n_state": self.n_state,
      "edges": [list(e) for e in self.edges()],
      "meta": self.meta,
      **self.identity,
    }
    return arrays, meta

  @classmethod
  def from_artifact(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> "CausalGraph":
    """The graph of `to_artifact`'s parts; a graph file written before artifacts had a header holds
    its matrices in `meta` (and `arrays` is empty)."""
    matrices = arrays or meta
    return cls(
      tuple(meta["input_names"]),
      tuple(meta["output_names"]),
      int(meta["n_state"]),
      np.asarray(matrices["adjacency"], bool),
      np.asarray(matrices["score"], np.float32),
      np.asarray(matrices["pvalue"], np.float64),
      {**meta.get("meta", {}), **identity.record(meta)},
    )

  def save(self, path: str | os.PathLike) -> Path:
    """One artifact (compact JSON for a .json path); DOT/PNG are for reading."""
    arrays, meta = self.to_artifact()
    return artifact.save(path, arrays, meta, kind=KIND, compress=True)

  @classmethod
  def load(cls, path: str | os.PathLike) -> "CausalGraph":
    return artifact.read(path, cls.from_artifact, "causal graph", KIND)

  def to_dot(self) -> str:
    """Graphviz DOT: states blue, actions orange, rewards green; edge width by score."""

    def q(s):
      return '"' + s.replace('"', "'") + '"'

    lines = ["digraph causal {", "  rankdir=LR;", "  node [style=filled, fontname=Helvetica];"]
    used_in = set(np.flatnonzero(self.adjacency.any(axis=1)))
    used_out = set(np.flatnonzero(self.adjacency.any(axis=0)))
    for j in sorted(used_in):
      color = "lightblue" if j < self.n_state else "orange"
      lines.append(f"  {q(self.input_names[j])} [fillcolor={color}];")
    for i in sorted(used_out):
      color = "lightblue" if i < self.n_state else "palegreen"
      lines.append(f"  {q(self.output_names[i])} [fillcolor={color}, shape=box];")
    for src, dst, s, _ in self.edges():
      lines.append(f'  {q(src)} -> {q(dst)} [penwidth={0.5 + 3 * s:.2f}, label="{s:.2f}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"
