#!/usr/bin/env bash
# Compare two commits of tumourmimic: per-trial RMS/max of `tumourmimic run --json` (the
# default run, and a trace replay when a trace file is given) must be identical, and the
# bench figures are measured for both, alternating, N times each (quote medians, and the
# load average printed next to each run).
#
#   examples/compare_commits.sh BASE NEW [TRACE.txt] [N]
#
# Each commit is checked out into a temporary git worktree; results go to $OUT
# (default /tmp/tumourmimic-compare). Run it on an idle machine for speed figures.
set -euo pipefail
base=$1; new=$2; trace=${3:-}; n=${4:-2}
out=${OUT:-/tmp/tumourmimic-compare}
mkdir -p "$out"
for rev in "$base" "$new"; do
  dir="$out/wt-$rev"
  [ -d "$dir" ] || git worktree add --detach "$dir" "$rev" >/dev/null
  (cd "$dir" && PYTHONPATH="$dir/src" python3 -m tumourmimic run --json > "$out/$rev-default.json")
  if [ -n "$trace" ]; then
    (cd "$dir" && PYTHONPATH="$dir/src" python3 -m tumourmimic run --motion "$trace" --start 100 \
       --duration 60 --trials 5 --json > "$out/$rev-trace.json")
  fi
done
python3 - "$out" "$base" "$new" <<'PY'
import json, sys
out, base, new = sys.argv[1:]
for kind in ("default", "trace"):
    try:
        a = json.load(open(f"{out}/{base}-{kind}.json"))["trials"]
        b = json.load(open(f"{out}/{new}-{kind}.json"))["trials"]
    except FileNotFoundError:
        continue
    pick = lambda ts: [(t["rms_mm"], t["max_mm"], t["rms_axis_mm"], t["max_axis_mm"]) for t in ts]
    print(kind, "identical" if pick(a) == pick(b) else "DIFFERENT", len(a), "trials")
PY
for i in $(seq "$n"); do
  for rev in "$base" "$new"; do
    dir="$out/wt-$rev"
    echo "bench $rev run $i, load: $(cut -d' ' -f1-3 /proc/loadavg)"
    (cd "$dir" && PYTHONPATH="$dir/src" python3 -m tumourmimic bench --json --repeats 3 \
       > "$out/$rev-bench-$i.json")
  done
done
python3 - "$out" "$base" "$new" "$n" <<'PY'
import json, statistics, sys
out, base, new, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
keys = ("realtime_factor", "loop_realtime_factor", "scipy_speedup", "controller_step_us",
        "cold_start_s", "warm_start_s")
for rev in (base, new):
    runs = [json.load(open(f"{out}/{rev}-bench-{i}.json")) for i in range(1, n + 1)]
    row = {k: [r.get(k) for r in runs] for k in keys}
    print(rev, {k: (statistics.median(v) if all(x is not None for x in v) else v, v)
                for k, v in row.items()})
PY
