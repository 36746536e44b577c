#!/usr/bin/env bash
# Background jobs on the GPU host that outlive the shell command that started them.
#   experiments/gpu/bg.sh start NAME CMD...    run CMD detached (its own process session, so the command's
#                                              end does not kill it); log runs/bg/NAME.log, exit code
#                                              in runs/bg/NAME.rc when it ends
#   experiments/gpu/bg.sh wait SECONDS NAME... wait until every NAME has ended or SECONDS have passed
#   experiments/gpu/bg.sh stop NAME...         end NAME's process session (SIGTERM, then SIGKILL)
#   experiments/gpu/bg.sh show NAME...         state and the last lines of each log
#   experiments/gpu/bg.sh export DIR           DIR/logs.tgz (every job's log, the small files under
#                                              runs/bg/*-out/) and DIR/bundle-N.tar: the runs/bg/JOB-out/*.tgz
#                                              archives (as JOB-out-NAME.tgz) in tars of <= 15 MiB
# A GPU host that stays up keeps runs/ (ignored) and such processes between commands, so one command can start
# several trainings that share the GPU while later commands wait for them and export their results.
# Set XLA_PYTHON_CLIENT_PREALLOCATE=false for jobs that share a GPU (JAX takes 75 % of it otherwise).
set -u
cd "$(dirname "$0")/../.."
B=runs/bg
mkdir -p "$B"
cmd=${1:?start|wait|stop|show|export}; shift
case "$cmd" in
  start)
    name=${1:?name}; shift
    rm -f "$B/$name.rc"
    setsid bash -c '"$@"; echo $? > "'"$B/$name.rc"'"' _ "$@" > "$B/$name.log" 2>&1 < /dev/null &
    echo $! > "$B/$name.pid"
    echo "started $name (pid $(cat "$B/$name.pid")): $*";;
  wait)
    limit=${1:?seconds}; shift; t0=$SECONDS
    while [ $((SECONDS - t0)) -lt "$limit" ]; do
      left=0; for n in "$@"; do [ -f "$B/$n.rc" ] || ! kill -0 "$(cat "$B/$n.pid" 2>/dev/null)" 2>/dev/null || left=1; done
      [ "$left" = 0 ] && break
      sleep 5
    done
    echo "waited $((SECONDS - t0)) s";;
  stop)
    for n in "$@"; do
      [ -f "$B/$n.pid" ] && [ ! -f "$B/$n.rc" ] || continue
      kill -TERM -- "-$(cat "$B/$n.pid")" 2>/dev/null; sleep 10; kill -KILL -- "-$(cat "$B/$n.pid")" 2>/dev/null
      echo "stopped $n"
    done;;
  show)
    for n in "$@"; do
      if [ -f "$B/$n.rc" ]; then echo "== $n: ended, rc $(cat "$B/$n.rc")"
      elif kill -0 "$(cat "$B/$n.pid" 2>/dev/null)" 2>/dev/null; then echo "== $n: running"
      else echo "== $n: ended without an exit code (stopped or killed)"; fi
      grep -v "Failed to import" "$B/$n.log" 2>/dev/null | tail -n 8
    done;;
  export)  # at most 8 files to copy back: every log and small file in one logs.tgz, plus each .tgz
    dir=${1:?dir}; mkdir -p "$dir"
    tar czf "$dir/logs.tgz" $(ls "$B"/*.log 2>/dev/null) $(find "$B" -path "$B/*-out/*" -type f ! -name "*.tgz" 2>/dev/null)
    # Result archives, bundled greedily into tars of at most 15 MiB (bundle-N.tar; a larger archive goes alone).
    python3 - "$dir" "$B"/*-out/*.tgz <<'PY'
import sys, tarfile
from pathlib import Path
out, files = Path(sys.argv[1]), sorted((Path(f) for f in sys.argv[2:] if Path(f).is_file()), key=lambda f: -f.stat().st_size)
bundles = []
for f in files:
  for b in bundles:
    if b[0] + f.stat().st_size <= 15 * 2**20:
      b[0] += f.stat().st_size; b[1].append(f); break
  else:
    bundles.append([f.stat().st_size, [f]])
for i, (_, fs) in enumerate(bundles):
  with tarfile.open(out / f"bundle-{i}.tar", "w") as t:
    for f in fs:
      t.add(f, arcname=f"{f.parent.name}-{f.name}")
PY
    n=$(ls "$dir" | wc -l); [ "$n" -le 8 ] || echo "bg.sh export: $n files in $dir, more than the 8 this export promises" >&2
    ls -la "$dir";;
  *) echo "bg.sh: unknown command $cmd (start|wait|stop|show|export)" >&2; exit 2;;
esac
