#!/usr/bin/env bash
# Two commits' compiled-loop and whole-run speed (examples/loop_bench.py), one process per
# commit, pinned to one core, alternating A B B A ..., N pairs; prints the paired ratios
# NEW / BASE (median and each pair). Run it on an idle machine.
#
#   examples/loop_bench_pair.sh BASE NEW [N] [CPU]
#
# Each commit is checked out into a git worktree under $OUT (default
# /tmp/tumourmimic-compare), as examples/compare_commits.sh does.
set -euo pipefail
base=$1; new=$2; n=${3:-8}; cpu=${4:-1}
out=${OUT:-/tmp/tumourmimic-compare}
script=$(cd "$(dirname "$0")" && pwd)/loop_bench.py
mkdir -p "$out"
for rev in "$base" "$new"; do
  [ -d "$out/wt-$rev" ] || git worktree add --detach "$out/wt-$rev" "$rev" >/dev/null
done
for i in $(seq "$n"); do
  if (( i % 2 )); then order="$base $new"; else order="$new $base"; fi
  for rev in $order; do
    dir="$out/wt-$rev"
    (cd "$dir" && PYTHONPATH="$dir/src" taskset -c "$cpu" python3 "$script" > "$out/lb-$rev-$i.json")
    echo "$rev pair $i, load $(cut -d' ' -f1 /proc/loadavg)"
  done
done
python3 - "$out" "$n" "$base" "$new" <<'PY'
import json, statistics, sys
out, n, a_rev, b_rev = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
for k in ("loop_min_s", "run_min_s"):
    a = [json.load(open(f"{out}/lb-{a_rev}-{i}.json"))[k] for i in range(1, n + 1)]
    b = [json.load(open(f"{out}/lb-{b_rev}-{i}.json"))[k] for i in range(1, n + 1)]
    r = [y / x for x, y in zip(a, b)]
    print(f"{k}: {a_rev} median {statistics.median(a):.4f} s, {b_rev} median "
          f"{statistics.median(b):.4f} s; paired {b_rev}/{a_rev} median "
          f"{statistics.median(r):.3f}, per pair {[round(v, 3) for v in r]}")
PY
