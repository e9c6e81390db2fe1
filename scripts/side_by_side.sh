#!/usr/bin/env bash
# Trains variants of one primitive side by side on one GPU, each for the same wall-clock, then
# evaluates each from its sub-task's own start over the task's full horizon (at full relief: no
# curriculum), the quickest same-card comparison of configurations or PPO settings. Like
# scripts/detached.sh, `launch` starts them detached (setsid) and returns; `poll SECONDS` waits at
# most that long, prints each training's iteration, curriculum level, S and action std, and once
# all are done prints S per variant (median over seeds, quantiles, the share of episodes past a
# given S) and packs the logs and the evaluation JSON into $COLLECT/side_by_side.tgz.
#
#   VARIANTS="climber:car-leg-stairs:1:--action-std 0.5;legged:examples/car_leg_stairs_legged_walker.py:1:" \
#     bash scripts/side_by_side.sh launch 600
#   bash scripts/side_by_side.sh poll 540       # again until it prints "[side] done"
#
# Settings (environment): VARIANTS (';'-separated NAME:TASK:SUBTASK:FLAGS; NAME a plain word, TASK a
# task id or file, FLAGS extra train/primitive.py flags; each variant trains in the sub-task's expert
# configuration, so a sub-task whose task declares a warm start starts from it first, uncounted in
# SECONDS, unless FLAGS says --no-warm-start), AB (working directory, default
# /tmp/l2r-side), NUM_ENVS (4096 per variant), EPISODES (256 per seed), SEEDS ("0 1 2"), EXTRA
# (flags for both train/primitive.py and scripts/evaluate.py: --device), EVAL_EXTRA (flags for the
# evaluation only, e.g. --seconds 1 for a CPU check), THRESHOLD (an S to count the episodes past, e.g. where a baseline stops; default
# none), COLLECT (default $OUT if set, else $AB/collect).
set -uo pipefail
cd "$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
AB=${AB:-/tmp/l2r-side}
verb=${1:-}
secs=${2:-}
die() { echo "[side] $*" >&2; exit 2; }
[[ "$verb" == launch || "$verb" == poll ]] || die "usage: bash scripts/side_by_side.sh launch SECONDS | poll SECONDS"
[[ "$secs" =~ ^[1-9][0-9]*$ ]] || die "$verb SECONDS must be a positive integer, got '$secs'"

if [[ "$verb" == launch ]]; then
  [[ -e "$AB/STARTED" ]] && die "$AB already holds a comparison (remove it first)"
  IFS=';' read -r -a specs <<< "${VARIANTS:-}"
  ((${#specs[@]} >= 1)) || die "VARIANTS is empty: give NAME:TASK:SUBTASK:FLAGS, ';'-separated"
  declare -A seen=()
  for spec in "${specs[@]}"; do
    IFS=: read -r name task sub extra <<< "$spec"
    [[ "$name" =~ ^[A-Za-z0-9_-]+$ ]] || die "variant name must be a plain word (letters, digits, _ and -), got '$name' in '$spec'"
    [[ -z "${seen[$name]:-}" ]] || die "variant name '$name' is given twice"
    seen[$name]=1
    [[ -n "$task" ]] || die "variant '$name' names no task"
    [[ "$sub" =~ ^[0-9]+$ ]] || die "variant '$name': SUBTASK must be a sub-task index, got '$sub'"
  done
  mkdir -p "$AB/logs"
  date +%s > "$AB/STARTED"
  for spec in "${specs[@]}"; do
    IFS=: read -r name task sub extra <<< "$spec"
    echo "$name" >> "$AB/VARIANTS"
    setsid nohup bash -c "python train/primitive.py --task '$task' --subtask $sub --configuration expert \
      --num-envs ${NUM_ENVS:-4096} --max-iterations 100000 --max-seconds $secs --save-interval 100000 \
      --log-dir '$AB/runs' --run-name $name $extra ${EXTRA:-} > '$AB/logs/$name.log' 2>&1 && \
      python scripts/evaluate.py --task '$task' --policy \"\$(ls -d '$AB'/runs/*/$name)\" --mode primitive \
      --subtask $sub --start-subtask $sub --episodes ${EPISODES:-256} --seeds ${SEEDS:-0 1 2} ${EXTRA:-} ${EVAL_EXTRA:-} \
      --json '$AB/logs/${name}_eval.json' > '$AB/logs/${name}_eval.log' 2>&1; echo \$? > '$AB/$name.done'" \
      > /dev/null 2>&1 < /dev/null &
  done
  echo "[side] launched $(wc -l < "$AB/VARIANTS") variants for $secs s each in $AB"
  exit 0
fi

[[ -e "$AB/STARTED" ]] || die "nothing launched in $AB"
ndone() { ls "$AB"/*.done 2>/dev/null | wc -l; }
progress() {
  echo "[side] $(( $(date +%s) - $(cat "$AB/STARTED") )) s since the launch"
  while read -r name; do
    line=$(grep -aE "Learning iteration|terrain_scale\b|S_last|action std|Error|error:" "$AB/logs/$name.log" 2>/dev/null \
      | tail -n 4 | sed 's/\x1b\[[0-9;]*m//g' | tr -s ' ' | paste -sd '|')
    echo "  $name: $line"
  done < "$AB/VARIANTS"
}
t0=$(date +%s); n=0
while (( $(ndone) < $(wc -l < "$AB/VARIANTS") )) && (( $(date +%s) - t0 < secs )); do
  sleep 10; (( ++n % 9 == 0 )) && progress
done
progress
(( $(ndone) < $(wc -l < "$AB/VARIANTS") )) && { echo "[side] still running"; exit 0; }
python - "$AB" "${THRESHOLD:-}" <<'PY'
import json, os, sys
import numpy as np
ab, thr = sys.argv[1], sys.argv[2]
for name in open(os.path.join(ab, "VARIANTS")).read().split():
  f = os.path.join(ab, "logs", f"{name}_eval.json")
  if not os.path.exists(f):
    print(f"  {name}: no evaluation (see logs/{name}.log and logs/{name}_eval.log)")
    continue
  d = json.load(open(f))
  s = np.array([x for v in d["seeds"].values() for x in v["S"]], float)
  past = f", {np.mean(s > float(thr)):.3f} of them past S {thr}" if thr else ""
  print(f"  {name}: median S {d['median_S']:.4f} (std across seeds {d['std_S_across_seeds']:.4f}; {s.size} episodes: "
        f"p75 {np.quantile(s, .75):.4f}, p90 {np.quantile(s, .9):.4f}, max {s.max():.4f}{past}); median "
        f"{np.median(s) * d['L_map']:.2f} m from the map's start; {d['device']}")
PY
COLLECT=${COLLECT:-${OUT:-$AB/collect}}
mkdir -p "$COLLECT" && tar -czf "$COLLECT/side_by_side.tgz" -C "$AB" logs VARIANTS
echo "[side] done; collected $COLLECT/side_by_side.tgz"
