"""Mode state with exact vs distilled (head) weights, beside precomputed weights, on one pipeline run.

Reads every finished sweep stage under the run directories given (the same policy and NCM, swept with
`--mode precomputed`, `--mode state` and `--mode state --state-weights head`; stages from other
pipelines are told apart by their config) and tabulates, per (lambda, tau) arm, the held-out mean
return of each source of weights, its change against lambda = 0, and the sweep's throughput. With
the head's held-out fidelity (stage `head`), this says whether the distilled weights steer the
policy the way the exact ones do.

  python experiments/compare_state_weights.py runs/pipeline-hopper-ppo-smoke runs/hopper-state \\
      --out experiments/results/weight_head/hopper-ppo-smoke-mjx
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from c2net_jax import storage  # noqa: E402
from c2net_jax.run_dir import RunDir  # noqa: E402
from c2net_jax.ncm.head import WeightHead  # noqa: E402
from c2net_jax.report.markdown import table  # noqa: E402


def _source(stage: Path) -> str:
  cfg = storage.read_json(stage / "config.json")
  mode = cfg["eval"]["mode"]
  if mode != "state":
    return mode
  refresh = cfg["eval"].get("state_refresh", 1)
  suffix = f"/{refresh}" if refresh != 1 else ""
  if "head" not in cfg:
    return "state[exact]" + suffix
  head_cfg = storage.read_json(stage.parent / f"head-{cfg['head']}" / "config.json")["head"]
  steps = "" if head_cfg["steps"] == 4000 else f", {head_cfg['steps']} steps"  # 4000: the default
  return f"state[head{steps}]" + suffix


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("runs", nargs="+", type=Path)
  ap.add_argument("--out", type=Path, required=True)
  args = ap.parse_args()
  sweeps, keys, heads = {}, set(), {}
  for run in args.runs:
    for stage in RunDir(run).stage_dirs("sweep"):
      cfg = storage.read_json(stage / "config.json")
      keys.add((cfg["fit"], cfg["train"]))
      sweeps[_source(stage)] = storage.read_json(stage / "sweep.json")
    for stage in RunDir(run).stage_dirs("head"):
      head = WeightHead.load(stage / "head")  # head.npz, or head.json of the earlier layout
      heads[f"{stage.name} ({head.config.steps} steps)"] = head.fidelity
  if not sweeps:
    raise SystemExit("no finished sweep stages under " + ", ".join(map(str, args.runs)))
  if len(keys) != 1:
    raise SystemExit(
      f"the sweeps come from {len(keys)} different (NCM, policy) pairs; compare one pipeline's"
    )
  sources = sorted(sweeps)
  arms = [(g["lam"], g["tau"]) for g in sweeps[sources[0]]["grid"]]
  rows = []
  for i, (lam, tau) in enumerate(arms):
    row = {"lam": lam, "tau": tau}
    for src in sources:
      grid = sweeps[src]["grid"]
      if (grid[i]["lam"], grid[i]["tau"]) != (lam, tau):
        raise SystemExit(f"{src}'s grid differs from {sources[0]}'s")
      base = grid[0]["heldout_mean"]
      row[f"{src} heldout"] = grid[i]["heldout_mean"]
      row[f"{src} change %"] = 100.0 * (grid[i]["heldout_mean"] - base) / abs(base)
    rows.append(row)
  agreement = {}  # every head's sweep against the exact weights' sweep, over the corrected arms
  for src in (s for s in sources if s.startswith("state[head") and "state[exact]" in sources):
    a = np.asarray([r["state[exact] change %"] for r in rows[1:]])
    b = np.asarray([r[f"{src} change %"] for r in rows[1:]])
    agreement[src] = {
      "pearson_change": float(np.corrcoef(a, b)[0, 1]) if len(a) > 1 else float("nan"),
      "max_abs_diff_change_pct_points": float(np.max(np.abs(a - b))),
      "same_sign": int(np.sum(np.sign(a) == np.sign(b))),
      "arms": int(len(a)),
      "chosen": {s: sweeps[s]["chosen"] for s in ("state[exact]", src)},
    }
  throughput = {s: sweeps[s]["timing"]["heldout"]["env_steps_per_s"] for s in sources}
  result = {
    "runs": [str(r) for r in args.runs],
    "sources": sources,
    "arms": rows,
    "head_fidelity": heads,
    "exact_vs_head": agreement,
    "heldout_env_steps_per_s": throughput,
    "heldout": {s: sweeps[s]["heldout"]["return"] for s in sources},
    "heldout_arm": {s: sweeps[s]["heldout_arm"] for s in sources},
  }
  storage.write_json(args.out / "compare.json", result)
  lines = [
    "# Held-out return per arm, by the source of the correction's weights",
    "",
    *table(
      ["lambda", "tau", *(f"{s}: return (change)" for s in sources)],
      [
        (
          f"{r['lam']:g}",
          f"{r['tau']:g}",
          *(f"{r[f'{s} heldout']:.1f} ({r[f'{s} change %']:+.1f} %)" for s in sources),
        )
        for r in rows
      ],
    ),
  ]
  lines += [
    "",
    "Held-out env steps/s of the sweep: "
    + ", ".join(f"{s} {v:,.0f}" for s, v in throughput.items()),
  ]
  for name, fid in heads.items():
    lines.append(
      f"Head `{name}`: held-out r2_state {fid['r2_state']:.3f}, rel. error {fid['rel_error']:.3f} "
      f"(W's state variation {fid['state_variation']:.3f})."
    )
  for src, agr in agreement.items():
    lines.append(
      f"Exact vs {src} over the {agr['arms']} corrected arms: Pearson {agr['pearson_change']:.3f} of the "
      f"changes, same sign in {agr['same_sign']}, largest gap {agr['max_abs_diff_change_pct_points']:.1f} "
      "percentage points."
    )
  storage.write_text(args.out / "compare.md", "\n".join(lines) + "\n")
  print("\n".join(lines))


if __name__ == "__main__":
  main()
