"""The report page: `page` lays out one or several runs (`page.write`), from `tables` (the summary,
weights, grid and comparison tables), `graph` (the causal subgraph as inline SVG) and `format`
(escaping, numbers and intervals, data URIs)."""
