"""Stage `report`: what a finished run shows a reader.

- `figures`: the pipeline's plots and the drawing of the causal graph (matplotlib).
- `markdown`: summary.md of a sweep or a pipeline run, a snapshot sweep's table, the controls.
- `html`: the self-contained HTML page of one or several runs (`html.page.write`).
- `video`: videos of the corrected policy beside the uncorrected one (`video.episode.make_video`).
- `explain`: the explanatory causal subgraph and one decision explained.
"""
