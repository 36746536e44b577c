"""The training seed as the unit of replication: the pipeline (with its controls) on several seeds.

For every (env, algo) and seed, runs `c2net pipeline --env ENV --algo ALGO --preset PRESET --seed S
--controls` into RUNS/<env>-<algo>-s<S> (each seed trains its own policy and collects, discovers and
fits with that seed; a rerun resumes), then tabulates across seeds into
RESULTS/<env>-<algo>-<preset>/{seeds.json,README.md}:

- per seed: the chosen (lambda, tau) and its held-out change (0 when lambda = 0 was chosen: nothing
  is corrected), the best validation arm's validation change and paired p, its held-out change and
  fall rates, the causal arm minus each control (paired within that seed's episodes, with its CI),
  the setting each control that chose one on validation chose, and the controls left out as inert
  (`c2net_jax.evaluate.controls.screen`: a sweep recorded before that rule gets it too);
- a seed whose uncorrected return is below a quarter of the median over the row's seeds is flagged
  as collapsed (a training run that failed where the others did not: hopper PPO sb3 seed 2, 200 of
  a median 2063); it stays in every figure, flagged;
- across seeds: the mean change with a 95 % Student-t CI over seeds, the fraction of seeds where a
  setting was chosen and its held-out CI is above zero, and per control the mean causal-minus-control
  difference with its CI over the seeds where that control ran (an inert one left out is not run);
- one sentence: "attributable to the causal weights" only when the change's CI over seeds is above
  zero and the causal arm beats every control with a CI over seeds above zero; otherwise what
  matched it.

  python experiments/seed_replication.py --envs hopper --algos ppo --seeds 0 1 2 3 4

A seed whose pipeline stops with an error (say, discovery finds no action->reward path, so there
is nothing to correct) is listed as stopped, with the error: it counts among the seeds tried, so the
fractions of seeds chosen and helped are over every seed, and the change and controls are over the
seeds that reached the sweep. A run directory holding the pipeline's `stopped.json` (its graph left
nothing to correct; a run landed from a GPU job, say) is tabulated as stopped, and not rerun.

The table is rewritten after every seed. `--jobs N` runs N seeds' pipelines at once, each in its own
process (a pipeline on the CPU keeps about one core busy). `--arm-chunk K` makes each seed's sweep
resumable, in groups of K arms kept as they finish (a walker2d SAC smoke sweep with its controls
takes over an hour on 2 cores). A seed whose run directory is gone keeps the row recorded in
seeds.json when that row was made with the same preset, `--eval-envs` and policy, so seeds run on
different machines or days add up (`--seeds 0 1 2` today, `--seeds 0 1 2 3 4` later).
RESULTS/README.md indexes every tabulated (env, algo, preset) with its verdict.

Trained baselines, one per seed (e.g. `c2net train --preset sb3 --seed S` then `c2net export`): with
`--policy 'experiments/results/baselines/hopper-sac-sb3-s{seed}'`, or one directory per seed
(`--seeds 0 1 --policy DIR0 DIR1`), each seed's pipeline corrects that policy (`c2net pipeline
--policy DIR`, no training) with collection and NCM seed S. `--eval-envs N`
sizes every sweep (paired episodes per arm); the command recorded beside the table names it.

Discovery variants (`--test rff`, `--action-squares`) and the stochastic policy (`--policy-mode
stochastic`: actions sampled, so episodes differ even from one initial state), passed to every seed's
pipeline, are rows of their own: RESULTS/<env>-<algo>-<preset>-rff (or -squares, -stochastic) and
RUNS/<env>-<algo>-<preset>-rff-s<S>.
A table made with other settings (preset, `--eval-envs`, variant) is never overwritten: the script
refuses it. Tabulate such a rerun into a folder of its own with `--results DIR` (the recorded command
names it), e.g. `--eval-envs 64 --results experiments/results/seeds-64`.

A seed whose run directory is gone but whose sweep.json is kept elsewhere (a committed
`c2net sweep --controls` of the same policy and NCM) is rebuilt from it with `--sweep SEED=PATH`
(one env and algo), keeping the device its recorded row names; the recorded command names the file.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import glob
import subprocess
import sys
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results" / "seeds"
sys.path.insert(0, str(ROOT))

from c2net_jax.evaluate.replication import (  # noqa: E402
  ENV_ORDER,
  PAPER,
  ci_text,
  collapsed_text,
  count_text,
  seed_row,
  seeds_text,
  summarize,
)
from c2net_jax.report.markdown import table  # noqa: E402
from c2net_jax.run_dir import RunDir  # noqa: E402


# Each discovery variant: its settings key, the suffix of its row's name and the pipeline's flags.
VARIANTS = {
  "test": ("rff", ("--test", "rff")),
  "action_squares": ("squares", ("--action-squares",)),
  "policy_mode": ("stochastic", ("--policy-mode", "stochastic")),
}


def variant_flags(settings: dict) -> list[tuple[str, ...]]:
  """The pipeline flags of the discovery variants in `settings`, one tuple per variant."""
  return [flags for key, (_, flags) in VARIANTS.items() if settings.get(key)]


def label(settings: dict) -> str:
  """The preset as tables show it, with the discovery variant a row was made with."""
  flags = [" ".join(f) for f in variant_flags(settings)]
  return settings["preset"] + (f" ({', '.join(flags)})" if flags else "")


def stopped_row(seed: int, rc: int, error: str | None) -> dict:
  """A seed whose pipeline exited with `rc` before its sweep, with the CLI's one-line error."""
  return {"seed": seed, "rc": rc, "error": error or f"exit code {rc}"}


def run_pipeline(cmd: list[str], prefix: str = "") -> tuple[int, str | None]:
  """Run one seed's `c2net pipeline`, passing its stderr through (each line after `prefix`); its
  exit code and the text of its `c2net: error:` line, if any."""
  proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
  error = None
  for line in proc.stderr:
    sys.stderr.write(prefix + line)
    if line.startswith("c2net: error:"):
      error = line[len("c2net: error:") :].strip()
  return proc.wait(), error


def _device(row: dict) -> str:
  trained = row.get("train_device")
  return row["device"] + (f" (trained on {trained})" if trained else "")


def markdown(
  env: str,
  algo: str,
  preset: str,
  rows: list[dict],
  s: dict,
  command: str,
  given: bool = False,
  stopped: list[dict] = (),
) -> str:
  """The README of one (env, algo): `given` when each seed's policy was trained beforehand (--policy)."""
  policy = (
    "corrects its own baseline, trained with that seed," if given else "trains its own policy"
  )
  tried = len(rows) + len(stopped)
  lines = [
    f"# {env}/{algo} ({preset}): {count_text(tried, 'training seed')}",
    "",
    f"Reproduce: `{command}`",
    "",
    f"Each seed {policy} and collects, discovers and fits with that seed; the sweep "
    "chooses (lambda, tau) on validation episodes and reports held-out episodes (the same initial "
    "states for every arm and control of a seed). Causal minus a control compares their reported "
    "arms (the chosen one, or the best validation arm where lambda = 0 was chosen) on the same "
    "held-out episodes. CIs across seeds are Student-t over the seeds, each control's over the seeds "
    "where it ran (a control that changes no action is left out, listed under the table); the "
    "within-seed figures are over episodes of one policy. A seed whose uncorrected return is below a "
    "quarter of the median over the seeds is marked collapsed. Stage seconds are each stage's wall "
    "time as its pipeline recorded it (a stage resumed after a kill counts its last process only; "
    "where seeds ran side by side, they shared the machine). *not recorded*: a row tabulated before "
    "seed rows recorded that figure.",
    "",
    f"**{s['sentence']}**",
    "",
    f"- Held-out change of the chosen setting (0 where lambda = 0 was chosen): {s['change']['mean']:+.2f} "
    f"[{ci_text(s['change']['ci'])}] ({s['pct_change']['mean']:+.2f} %), "
    f"over the {count_text(len(rows), 'seed')} that reached the sweep.",
    f"- Seeds where a setting was chosen on validation: {s['fraction_chosen']:.0%}; where it also "
    f"helped on held-out episodes (CI above 0): {s['fraction_helped']:.0%} (of {count_text(tried, 'seed')} "
    f"tried{_collapsed_note(rows, s)}).",
    *([_detectable_line(s)] if s.get("mde_pct") is not None or s.get("paper_vs_ci") else []),
    *[
      f"- Seed {r['seed']} stopped before the sweep (exit code {r['rc']}): {r['error']}"
      for r in stopped
    ],
    "",
  ]
  failed = set(s.get("collapsed", []))
  cells = []
  for r in rows:
    worst = min(r["causal_minus_control"], key=r["causal_minus_control"].get)
    cells.append(
      (
        f"{r['seed']}{' (collapsed)' if r['seed'] in failed else ''}",
        _device(r),
        f"{r['baseline_return']:.1f}",
        f"({r['chosen'][0]:g}, {r['chosen'][1]:g})",
        f"{r['chosen_change']:+.2f}",
        f"({r['reported_arm'][0]:g}, {r['reported_arm'][1]:g})",
        f"{r['reported_change']:+.2f} [{r['reported_ci'][0]:.2f}, {r['reported_ci'][1]:.2f}]",
        f"{worst} ({r['causal_minus_control'][worst]:+.2f})",
        _validation(r),
        _falls(r),
        _chosen_controls(r),
        _stage_seconds(r),
      )
    )
  lines += table(
    (
      "seed",
      "device",
      "baseline return",
      "chosen (lambda, tau)",
      "chosen change",
      "best validation arm",
      "its change [within-seed CI]",
      "strongest control (causal minus it)",
      "its validation change (paired p)",
      "its falls unc. / corr.",
      "controls that chose a setting on validation",
      "stage s: train / collect / fit / sweep",
    ),
    cells,
  )
  left_out = [
    f"- Seed {r['seed']}: left out as no placebo: {label} ({why})."
    for r in rows
    for label, why in r.get("excluded_controls", {}).items()
  ]
  lines += ([""] + left_out) if left_out else []
  versus = sorted(s["causal_minus_control"].items(), key=lambda kv: kv[1]["mean"])
  lines += [
    "",
    *table(
      ("control", "causal minus control, mean over seeds [95 % CI]", "seeds"),
      [(c, f"{v['mean']:+.2f} [{ci_text(v['ci'])}]", v["n"]) for c, v in versus],
    ),
  ]
  return "\n".join(lines) + "\n"


NOT_RECORDED = "not recorded"  # a row tabulated before its seed rows recorded the figure


def _collapsed_note(rows: list[dict], s: dict) -> str:
  failed = s.get("collapsed", [])
  if not failed:
    return ""
  helped = [r["seed"] for r in rows if r["seed"] in failed and r["helped"]]
  rest = [k for k in failed if k not in helped]
  parts = [f"{seeds_text(helped)}, counted as helped, {collapsed_text(helped)}"] if helped else []
  parts += [f"{seeds_text(rest)} {collapsed_text(rest)}"] if rest else []
  return "; " + "; ".join(parts)


def _helped_collapsed(rows: list[dict], s: dict) -> str:
  """' (1 of them collapsed)' where helped seeds include collapsed policies."""
  k = sum(r["helped"] for r in rows if r["seed"] in s.get("collapsed", []))
  return f" ({k} of them collapsed)" if k else ""


def _validation(r: dict) -> str:
  v = r.get("reported_validation")
  return NOT_RECORDED if v is None else f"{v['pct_change']:+.1f} % (p = {v['paired_p']:.2g})"


def _falls(r: dict) -> str:
  f = r.get("fall_rate")
  return NOT_RECORDED if f is None else f"{f['baseline']:.2f} / {f['treated']:.2f}"


def _chosen_controls(r: dict) -> str:
  chosen = r.get("controls_chosen")
  if chosen is None:
    return NOT_RECORDED
  return ", ".join(f"{c} ({lt[0]:g}, {lt[1]:g})" for c, lt in chosen.items()) or "none"


def _stage_seconds(r: dict) -> str:
  """Wall seconds of the seed's stages ('-' for a stage it did not run, e.g. train with --policy)."""
  t = r.get("stage_s")
  if t is None:
    return NOT_RECORDED
  cells = [f"{t[k]:.0f}" if k in t else "-" for k in ("train", "collect", "fit", "sweep")]
  return " / ".join(cells) + (" (sweep resumed)" if r.get("sweep_resumed") else "")


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--envs", nargs="+", default=["hopper"])
  p.add_argument("--algos", nargs="+", default=["ppo"])
  p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
  p.add_argument("--preset", default="smoke")
  p.add_argument("--runs", type=Path, default=ROOT / "runs" / "seeds")
  p.add_argument("--results", type=Path, default=RESULTS)
  p.add_argument(
    "--policy",
    nargs="+",
    default=None,
    help="the trained policy directory of each seed (one env and algo; no training): one path with "
    "{seed} in it, or one path per --seeds entry, in that order",
  )
  p.add_argument("--eval-envs", type=int, default=None, help="paired episodes per sweep arm")
  p.add_argument(
    "--test",
    choices=["fisherz", "rff"],
    default="fisherz",
    help="the pipeline's CI test (rff: a row of its own)",
  )
  p.add_argument(
    "--action-squares",
    action="store_true",
    help="the pipeline's --action-squares (a row of its own)",
  )
  p.add_argument(
    "--policy-mode",
    choices=("deterministic", "stochastic"),
    default="deterministic",
    help="the pipeline's --policy-mode; stochastic (sampled actions, episodes that differ even from "
    "one initial state) is a row of its own",
  )
  p.add_argument(
    "--arm-chunk",
    type=int,
    default=None,
    help="the pipeline's --arm-chunk: each seed's sweep runs its arms in groups of this many, kept "
    "as they finish, so a killed seed resumes its sweep at its first unfinished group (default: "
    "the preset's); it changes no result beyond float rounding, so it is not a setting of the row",
  )
  p.add_argument(
    "--tabulate-only", action="store_true", help="tabulate the finished seeds, run nothing"
  )
  p.add_argument(
    "--jobs",
    type=int,
    default=1,
    help="seeds whose pipelines run at once, each in its own process (a pipeline on the CPU keeps "
    "about one core busy, so 2 on a 2-core machine); the table is rewritten as each one finishes",
  )
  p.add_argument(
    "--sweep",
    nargs="+",
    default=[],
    metavar="SEED=PATH",
    help="rebuild a seed whose run directory is gone from a kept sweep.json of it (one env and algo)",
  )
  args = p.parse_args()
  if args.jobs < 1:
    p.exit(2, f"{p.prog}: error: --jobs must be at least 1, got {args.jobs}\n")
  if args.arm_chunk is not None and args.arm_chunk < 1:
    p.exit(2, f"{p.prog}: error: --arm-chunk must be at least 1, got {args.arm_chunk}\n")
  kept = {}
  for item in args.sweep:
    seed, sep, path = item.partition("=")
    if not sep or not seed.isdigit() or not Path(path).is_file():
      p.error(f"--sweep takes SEED=PATH with PATH a sweep.json, got {item!r}")
    kept[int(seed)] = Path(path)
  if kept and (len(args.envs) != 1 or len(args.algos) != 1):
    p.error("--sweep needs exactly one --envs and one --algos (its env and algo)")
  policies = None
  if args.policy is not None:
    if len(args.envs) != 1 or len(args.algos) != 1:
      p.error("--policy needs exactly one --envs and one --algos (its env and algo)")
    if len(args.policy) == 1 and "{seed}" in args.policy[0]:
      policies = {s: args.policy[0].format(seed=s) for s in args.seeds}
    elif len(args.policy) == len(args.seeds):
      policies = dict(zip(args.seeds, args.policy))
    else:
      p.error(
        f"--policy takes one path with {{seed}} in it or one path per seed ({len(args.seeds)}), "
        f"got {len(args.policy)}"
      )
  extra = [] if args.eval_envs is None else ["--eval-envs", str(args.eval_envs)]
  # Variants only enter the settings (and the row's name) when used, so plain rows keep theirs.
  variant = {"test": "rff"} if args.test == "rff" else {}
  if args.action_squares:
    variant["action_squares"] = True
  if args.policy_mode == "stochastic":
    variant["policy_mode"] = "stochastic"
  extra += [arg for flags in variant_flags(variant) for arg in flags]
  name = args.preset + "".join(f"-{VARIANTS[k][0]}" for k in variant)
  # The recorded command names a results folder other than the default (so it reproduces there).
  results = args.results.resolve()
  shown = results.relative_to(ROOT) if results.is_relative_to(ROOT) else args.results
  recorded_args = extra + ([] if results == RESULTS else ["--results", str(shown)])
  recorded_args += (["--sweep"] + [f"{k}={v}" for k, v in sorted(kept.items())]) if kept else []
  from c2net_jax import storage

  for env in args.envs:
    for algo in args.algos:
      dest = args.results / f"{env}-{algo}-{name}"
      settings = {"preset": args.preset, "eval_envs": args.eval_envs, **variant}
      try:
        recorded, recorded_stops = recorded_rows(dest / "seeds.json", settings, policies)
      except ValueError as e:
        print(f"seed_replication.py: error: {e}", file=sys.stderr)
        sys.exit(2)
      rows = {seed: recorded[seed] for seed in args.seeds if seed in recorded}
      stops = {seed: recorded_stops[seed] for seed in args.seeds if seed in recorded_stops}

      def out_of(seed: int) -> Path:
        return args.runs / f"{env}-{algo}-{name}-s{seed}"

      def pipeline(seed: int) -> tuple[int, int, str | None, float]:
        t0 = time.time()
        cmd = [sys.executable, "-m", "c2net_jax.cli", "pipeline"]
        cmd += ["--env", env, "--algo", algo] if policies is None else ["--policy", policies[seed]]
        cmd += ["--preset", args.preset, "--seed", str(seed), "--controls"]
        cmd += ["--out", str(out_of(seed)), *extra]
        cmd += [] if args.arm_chunk is None else ["--arm-chunk", str(args.arm_chunk)]
        rc, error = run_pipeline(cmd, f"[seed {seed}] " if args.jobs > 1 else "")
        return seed, rc, error, time.time() - t0

      def tabulate(seed: int) -> None:
        out = out_of(seed)
        sweeps = sorted(glob.glob(str(out / "stages" / "sweep-*" / "sweep.json")))
        if (out / "summary.json").is_file() and sweeps:
          summary = storage.read_json(out / "summary.json")
          device = summary["device"]
          trained = policies[seed] if policies else next(iter(out.glob("stages/train-*/run")), None)
          train_device = (
            storage.read_json(Path(trained) / "run.json").get("device")
            if trained and (Path(trained) / "run.json").is_file()
            else None
          )
          # A given policy was trained elsewhere: its train stage only copied it.
          stage_s = summary.get("stage_wall_s")
          if stage_s is not None and policies:
            stage_s = {k: v for k, v in stage_s.items() if k != "train"}
          rows[seed] = seed_row(seed, storage.read_json(sweeps[-1]), device, train_device, stage_s)
          stops.pop(seed, None)
        elif (stopped := RunDir(out).stopped_json).is_file():  # for good (landed from elsewhere)
          stops[seed] = stopped_row(seed, 2, storage.read_json(stopped)["error"])
        elif seed in kept:
          rows[seed] = kept_row(seed, kept[seed], rows.get(seed), settings)

      todo = [
        seed
        for seed in args.seeds
        if not args.tabulate_only
        and not (out_of(seed) / "summary.json").is_file()
        and not RunDir(out_of(seed)).stopped_json.is_file()
        and seed not in rows
        and seed not in stops
      ]
      if todo and rows:  # the seeds so far, so a run stopped during this one keeps them
        write_table(dest, env, algo, args.preset, rows, settings, policies, recorded_args, stops)
      with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        for done in concurrent.futures.as_completed([pool.submit(pipeline, s) for s in todo]):
          seed, rc, error, seconds = done.result()
          print(f"{env}/{algo} seed {seed}: rc {rc} after {seconds:.0f} s", flush=True)
          if rc != 0:
            stops[seed] = stopped_row(seed, rc, error)
          tabulate(seed)
          if rows:  # rewritten as each seed finishes
            write_table(
              dest, env, algo, args.preset, rows, settings, policies, recorded_args, stops
            )
      for seed in args.seeds:
        if seed not in todo:
          tabulate(seed)
      if rows:
        write_table(dest, env, algo, args.preset, rows, settings, policies, recorded_args, stops)
        s = summarize(list(rows.values()), [stops[k] for k in sorted(stops)])
        print(f"{env}/{algo}: {s['sentence']}", flush=True)
      elif stops:  # a table needs one seed that reached the sweep
        print(f"{env}/{algo}: no seed reached the sweep; nothing tabulated", flush=True)


def kept_row(seed: int, path: Path, recorded: dict | None, settings: dict) -> dict:
  """Seed `seed`'s row rebuilt from a kept sweep.json, with the devices of its `recorded` row."""
  from c2net_jax import storage

  sweep = storage.read_json(path)
  n = sweep["heldout"]["return"]["n"]
  if settings.get("eval_envs") not in (None, n):
    raise SystemExit(
      f"seed_replication.py: error: {path} has {n} paired episodes per arm, the table "
      f"{settings['eval_envs']}"
    )
  device = recorded["device"] if recorded else NOT_RECORDED
  return seed_row(seed, sweep, device, (recorded or {}).get("train_device"))


def recorded_rows(
  path: Path, settings: dict, policies: dict[int, str] | None
) -> tuple[dict[int, dict], dict[int, dict]]:
  """Rows and stopped seeds of an earlier tabulation made with the same settings, each by seed.

  A seed whose run directory is gone (another machine, a cleaned `runs/`) keeps its recorded row
  (or its stop) instead of being run again; a row made with another policy is not reused. A table
  made with other settings raises ValueError (it would be overwritten).
  """
  if not path.is_file():
    return {}, {}
  from c2net_jax import storage

  old = storage.read_json(path)
  if old.get("settings") != settings:
    raise ValueError(
      f"{path} was made with other settings ({old.get('settings')}, now {settings}); "
      "move it away or pass the settings it was made with"
    )
  given = old.get("policies") or {}

  def same_policy(seed: int) -> bool:
    return (policies is None and not given) or bool(
      policies and given.get(str(seed)) == policies.get(seed)
    )

  return (
    {r["seed"]: r for r in old["rows"] if same_policy(r["seed"])},
    {r["seed"]: r for r in old.get("stopped", []) if same_policy(r["seed"])},
  )


def _detectable_line(s: dict) -> str:
  lo, hi = s["pct_change"]["ci"]
  mde = (
    "none to give: the change does not vary over the seeds"
    if s.get("mde_pct") is None
    else f"{s['mde_pct']:.1f} % of the uncorrected return"
  )
  line = (
    f"- Minimum detectable effect over these seeds ({s['power']:.0%} power, two-sided 5 %): {mde}; "
    f"the change in % over seeds is {s['pct_change']['mean']:+.1f} [{lo:.1f}, {hi:.1f}] %"
  )
  if s.get("paper_vs_ci") is None:
    return line + "."
  where = {"inside": "inside it", "above": "above it", "below": "below it"}[s["paper_vs_ci"]]
  return line + f", and the paper's {s['paper_pct']:+.1f} % lies {where}."


def _paper_cell(s: dict) -> str:
  cell = "n/a (no spread over seeds)" if s.get("mde_pct") is None else f"{s['mde_pct']:.1f} %"
  return cell + (
    f"; paper {s['paper_pct']:+.1f} % {s['paper_vs_ci']}" if s.get("paper_vs_ci") else ""
  )


def write_table(
  dest: Path,
  env: str,
  algo: str,
  preset: str,
  by_seed: dict[int, dict],
  settings: dict,
  policies: dict[int, str] | None,
  extra: list[str],
  stopped_by_seed: dict[int, dict] | None = None,
) -> None:
  """seeds.json and README.md of one (env, algo) over its rows (and stopped seeds) by seed, then
  RESULTS/README.md."""
  from c2net_jax import storage

  rows = [by_seed[k] for k in sorted(by_seed)]
  stopped = [stopped_by_seed[k] for k in sorted(stopped_by_seed or {})]
  s = summarize(rows, stopped, PAPER.get((env, algo)))
  tried = sorted([r["seed"] for r in rows + stopped])
  command = (
    f"python experiments/seed_replication.py --envs {env} --algos {algo} --preset "
    f"{preset} --seeds {' '.join(str(k) for k in tried)}"
    + ("" if policies is None else " --policy " + " ".join(policies[k] for k in tried))
    + "".join(f" {a}" for a in extra)
  )
  used = None if policies is None else {str(k): policies[k] for k in tried}
  record = {"rows": rows, "summary": s, "command": command, "settings": settings, "policies": used}
  if stopped:
    record["stopped"] = stopped
  storage.write_json(dest / "seeds.json", record)
  storage.write_text(
    dest / "README.md",
    markdown(env, algo, label(settings), rows, s, command, policies is not None, stopped),
  )
  write_index(dest.parent)


def write_index(results: Path) -> None:
  """RESULTS/README.md: one line per tabulated (env, algo, preset), from every RESULTS/*/seeds.json."""
  from c2net_jax import storage

  tables = []
  for path in results.glob("*/seeds.json"):
    t = storage.read_json(path)
    env, algo = path.parent.name.split("-")[:2]
    preset = t["settings"]["preset"]
    tables.append(
      ((ENV_ORDER.get(env, len(ENV_ORDER)), preset != "smoke", path.parent.name), env, algo, t)
    )
  lines = [
    "# Across training seeds",
    "",
    "Each row: the pipeline (with its placebo controls) on several training seeds of one env and "
    "algorithm, each seed with its own policy, collection and NCM. The change is the chosen setting's "
    "held-out change (0 where lambda = 0 was chosen), its CI Student-t over seeds; a seed is helped "
    "when a setting was chosen and its held-out CI is above 0. Each row's folder has the per-seed "
    "table and the command that reproduces it. The minimum detectable effect is the mean change in % a "
    "t-test over these seeds would detect with 80 % power (two-sided 5 %), from their spread; the "
    "paper's figure is placed against the CI over seeds of the change in %.",
    "",
  ]
  cells = []
  for (*_, name), env, algo, t in sorted(tables, key=lambda x: x[0]):
    s, rows, stops = t["summary"], t["rows"], t.get("stopped", [])
    c, pct = s["change"], s["pct_change"]
    episodes = sorted({r["episodes"] for r in rows})
    ci = ci_text(c["ci"])
    cells.append(
      (
        env,
        algo,
        label(t["settings"]),
        f"{len(rows)}{f' (+{len(stops)} stopped)' if stops else ''}",
        ", ".join(str(e) for e in episodes),
        f"{c['mean']:+.2f} [{ci}] ({pct['mean']:+.1f} %)",
        f"{s['fraction_helped']:.0%}{_helped_collapsed(rows, s)}",
        _paper_cell(s),
        f"[{s['sentence']}]({name}/README.md)",
      )
    )
  header = (
    "env",
    "algo",
    "preset",
    "seeds",
    "episodes per arm",
    "mean change [95 % CI over seeds]",
  )
  against = "minimum detectable effect; the paper's figure against the CI"
  lines += table((*header, "seeds helped", against, "verdict"), cells)
  storage.write_text(results / "README.md", "\n".join(lines) + "\n")


if __name__ == "__main__":
  main()
