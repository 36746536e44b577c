"""Stage `discover`: which input (s_t, a_t) drives which output (s_t+1, reward components).

`discovery` tests every candidate edge at once (`discover_graph`; the tests are described there),
`citests` holds the tests' batched statistics and `config` their options (`DiscoverConfig`).
"""

from c2net_jax.discover.config import CONDITIONINGS, TESTS, DiscoverConfig
from c2net_jax.discover.discovery import discover_arrays, discover_graph, edge_metrics

__all__ = [
  "CONDITIONINGS",
  "TESTS",
  "DiscoverConfig",
  "discover_arrays",
  "discover_graph",
  "edge_metrics",
]
