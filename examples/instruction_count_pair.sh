#!/usr/bin/env bash
# Machine instructions of the compiled loop and of a whole run (examples/loop_instructions.py,
# counted by valgrind's callgrind) for several commits; prints each count and its ratio to
# the first commit's. The counts do not depend on the machine's load, so this may run
# while other work shares the machine.
#
#   examples/instruction_count_pair.sh BASE NEW [NEW ...]
#
# PROFILE=FILE: every commit runs with that controller profile instead of its own
# (copied over src/tumourmimic/data/controller.toml in a separate worktree,
# $OUT/wt-REV-profile-HASH), so that code changes are compared without a change of
# tuning. Each commit is checked out into a git worktree under $OUT (default
# /tmp/tumourmimic-compare), as examples/compare_commits.sh does. JOBS (default 2) commits
# are counted at a time.
set -euo pipefail
out=${OUT:-/tmp/tumourmimic-compare}
jobs=${JOBS:-2}
script=$(cd "$(dirname "$0")" && pwd)/loop_instructions.py
mkdir -p "$out"
tag=""
if [ -n "${PROFILE:-}" ]; then
  tag="-profile-$(sha256sum "$PROFILE" | cut -c1-8)"
fi
dirs=()
for rev in "$@"; do
  dir="$out/wt-$rev$tag"
  [ -d "$dir" ] || git worktree add --detach "$dir" "$rev" >/dev/null
  if [ -n "$tag" ]; then
    cp "$PROFILE" "$dir/src/tumourmimic/data/controller.toml"
  fi
  dirs+=("$dir")
done
count() {  # DIR REV MODE
  (cd "$1" && PYTHONPATH="$1/src" python3 "$script" "$3" > "$out/ic-$2$tag-$3.json")
}
export -f count
export script out tag
for i in "${!dirs[@]}"; do
  for mode in loop run; do
    printf '%s\t%s\t%s\n' "${dirs[$i]}" "${@:$((i + 1)):1}" "$mode"
  done
done | xargs -P "$jobs" -L 1 bash -c 'count "$0" "$1" "$2"'
python3 - "$out" "$tag" "$@" <<'PY'
import json, sys
out, tag, revs = sys.argv[1], sys.argv[2], sys.argv[3:]
for mode in ("loop", "run"):
    n = {r: json.load(open(f"{out}/ic-{r}{tag}-{mode}.json"))["instructions"] for r in revs}
    base = n[revs[0]]
    print(f"{mode}: " + ", ".join(f"{r} {n[r] / 1e9:.3f} G ({n[r] / base:.4f})" for r in revs))
PY
