#!/usr/bin/env bash
# Reproduces the GPU figures of BENCHMARKS.md (the seven tasks' env against raw MJWarp) and the
# RESULTS.md comparison (hierarchy vs heuristic vs each primitive) on one GPU, in a fixed
# wall-clock budget: every primitive of every task trains at the same time (sharing the GPU)
# for PRIM_SECONDS, then every task's scheduler for SCHED_SECONDS, then the comparisons.
#
#   bash scripts/reproduce.sh                   # defaults below; results in $OUT_DIR
#   TASKS="car-leg-stairs" PRIM_SECONDS=900 bash scripts/reproduce.sh
#
# Settings (environment): TASKS (default "car-leg-stairs fly-walk-mount"), NUM_ENVS (4096),
# PRIM_SECONDS (600), SCHED_SECONDS (300), MAX_ITERATIONS (100000: the budgets decide),
# BENCH (1: benchmark every registered task first), EPISODES (64), SEEDS ("0 1 2"), EVAL_SECONDS
# (the task's horizon), EXTRA (more flags for every training, e.g. "--small --device cpu" for a
# CPU smoke run), PRIM_EXTRA (flags for the primitives only, e.g. "--configuration expert"), SCHED_EXTRA
# (flags for the schedulers only, e.g. "--num-envs 1024 --num-steps-per-env 8": later flags win),
# PRIM_ITERATIONS (iteration caps by sub-task index, e.g. "60": sub-task 0 of every task stops after
# 60 iterations and leaves the card to the others; "-" or a missing entry: MAX_ITERATIONS; "0": not
# trained, its checkpoint must already be in $OUT_DIR/runs/<task>/pipeline/subtask_<i>/, e.g. to go
# on from an earlier run with PRIM_EXTRA="... --resume" for the others), PRIM_EXTRA_<i> (flags for sub-task i
# only, after PRIM_EXTRA, e.g. PRIM_EXTRA_1="--num-envs 8192 --action-std 0.5"), PRIM_SAVE_INTERVAL (100),
# BENCH_TASKS (default: every registered task), BUDGET_SECONDS (a whole-run budget: PRIM_SECONDS
# becomes what is left after the benches minus SCHED_SECONDS and EVAL_RESERVE, default 300), OUT_DIR
# (results/<timestamp>). Logs: $OUT_DIR/logs/; summaries: $OUT_DIR/bench_tasks.jsonl and
# $OUT_DIR/runs/<task>/pipeline/compare.{json,md}, all of them in $OUT_DIR/RESULTS.md; $OUT_DIR/DONE once finished.
# STOP_AFTER=primitives ends the run after the primitives (no scheduler, no comparison). SCHED_SECONDS=0
# trains no scheduler but still compares: the heuristic and each primitive (a lease too short for the
# scheduler still says whether the heuristic over these primitives beats the best one). COMPARE_EXTRA: more
# flags for scripts/compare.py (e.g. "--lookaheads 5": the heuristic at a 5-m lookahead as well).
# PRIM_COPY ("DST=SRC ...", e.g. "2=0"): sub-task DST is not trained; once the primitives are done, SRC's
# run directory is copied in its place and its run.json says copied_from (e.g. a walker that walks both
# tunnels of fly-walk-mount, whose terrain profiles are the same).
# In a reused OUT_DIR, a primitive or scheduler trained anew (no --resume in its flags) first moves the
# earlier training's directory aside to DIR.before-<time>: the trainers refuse to write beside checkpoints.
set -euo pipefail
cd "$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
read -r -a PRIM_ITERS <<< "${PRIM_ITERATIONS:-}"
for n in "${PRIM_ITERS[@]}"; do
  [[ "$n" == "-" || "$n" =~ ^(0|[1-9][0-9]*)$ ]] || { echo "[reproduce] PRIM_ITERATIONS entries must be integers >= 0 or -, got '$n'" >&2; exit 2; }
done
# an environment that already has the stack (e.g. a GPU machine without network, PYTHONPATH set) is used as is
if ! python -c "import torch, warp, mujoco_warp, rsl_rl, l2r_warp" 2>/dev/null; then
  source scripts/install.sh
fi
TASKS=${TASKS:-"car-leg-stairs fly-walk-mount"}
NUM_ENVS=${NUM_ENVS:-4096}
PRIM_SECONDS=${PRIM_SECONDS:-600}
SCHED_SECONDS=${SCHED_SECONDS:-300}
MAX_ITERATIONS=${MAX_ITERATIONS:-100000}
BENCH=${BENCH:-1}
EPISODES=${EPISODES:-64}
SEEDS=${SEEDS:-"0 1 2"}
EVAL_SECONDS=${EVAL_SECONDS:-}
EXTRA=${EXTRA:-}
PRIM_EXTRA=${PRIM_EXTRA:-}
SCHED_EXTRA=${SCHED_EXTRA:-}
BENCH_TASKS=${BENCH_TASKS:-}
BUDGET_SECONDS=${BUDGET_SECONDS:-}
EVAL_RESERVE=${EVAL_RESERVE:-300}
OUT_DIR=${OUT_DIR:-results/$(date +%Y%m%d-%H%M%S)}
PRIM_SAVE_INTERVAL=${PRIM_SAVE_INTERVAL:-100}
[[ "$SCHED_SECONDS" =~ ^(0|[1-9][0-9]*)$ ]] || { echo "[reproduce] SCHED_SECONDS must be an integer >= 0 (0: no scheduler), got '$SCHED_SECONDS'" >&2; exit 2; }
[[ "$PRIM_SAVE_INTERVAL" =~ ^[1-9][0-9]*$ ]] || { echo "[reproduce] PRIM_SAVE_INTERVAL must be a positive integer, got '$PRIM_SAVE_INTERVAL'" >&2; exit 2; }
has_checkpoint() { compgen -G "$1/model_*.pt" > /dev/null; }  # has_checkpoint DIR: DIR holds a model_*.pt
declare -A COPY_OF  # PRIM_COPY: DST -> SRC, checked by l2r_warp.cli.parse_copies (as train/pipeline.py --copy)
declare -A NSUB  # sub-tasks per task, read once
for t in $TASKS; do  # a sub-task that is not trained (PRIM_ITERATIONS entry 0) needs its checkpoint now, not after the benches
  plan=$(python -c "import sys
from l2r_warp.cli import parse_copies
from tasks import get_task
n = len(get_task(sys.argv[1]).subtasks)
try:
  copies = parse_copies(sys.argv[2].split(), n, sys.argv[1], 'PRIM_COPY')
except ValueError as e:
  sys.exit(f'[reproduce] {e}')
print(n, *(f'{d}={s}' for d, s in copies.items()))" "$t" "${PRIM_COPY:-}") || exit 2
  read -r -a plan <<< "$plan"
  NSUB[$t]=${plan[0]}
  for c in "${plan[@]:1}"; do COPY_OF[${c%=*}]=${c#*=}; done
  for ((i = 0; i < NSUB[$t]; i++)); do
    [[ -n "${COPY_OF[$i]:-}" ]] && continue  # a copy needs no checkpoint of its own
    if [[ "${PRIM_ITERS[$i]:--}" == 0 ]] && ! has_checkpoint "$OUT_DIR/runs/$t/pipeline/subtask_$i"; then
      echo "[reproduce] PRIM_ITERATIONS entry $i is 0 (not trained) but $OUT_DIR/runs/$t/pipeline/subtask_$i/ has no model_*.pt checkpoint" >&2
      exit 2
    fi
  done
done
[[ -z "${STOP_AFTER:-}" || "$STOP_AFTER" == primitives ]] || { echo "[reproduce] STOP_AFTER must be empty or 'primitives', got '$STOP_AFTER'" >&2; exit 2; }
for v in $(compgen -v PRIM_EXTRA_); do  # a sub-task's own flags must name one of every task's sub-tasks (a typo trains nothing)
  i=${v#PRIM_EXTRA_}
  for t in $TASKS; do
    [[ "$i" =~ ^[0-9]+$ ]] && ((i < NSUB[$t])) || { echo "[reproduce] $v: $t has sub-tasks 0..$((NSUB[$t] - 1)), so '$i' is none of them" >&2; exit 2; }
  done
done
T0=$(date +%s)
mkdir -p "$OUT_DIR/logs"
CARD=$(python -c 'import torch; print(torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu")')
echo "[reproduce] $CARD; results in $OUT_DIR"

if [[ "$BENCH" == 1 ]]; then
  [[ -n "$BENCH_TASKS" ]] || BENCH_TASKS=$(python -c "from tasks import list_tasks; print(' '.join(list_tasks()))")
  for t in $BENCH_TASKS; do
    python scripts/bench.py --task "$t" --num-envs "$NUM_ENVS" --env-steps $((NUM_ENVS * 244)) \
      >> "$OUT_DIR/bench_tasks.jsonl" 2>> "$OUT_DIR/logs/bench.err" || echo "[reproduce] bench $t failed (see logs/bench.err)"
  done
fi

if [[ -n "$BUDGET_SECONDS" ]]; then  # a fixed lease: the primitives get what the benches left
  PRIM_SECONDS=$((BUDGET_SECONDS - ($(date +%s) - T0) - SCHED_SECONDS - EVAL_RESERVE))
  if ((PRIM_SECONDS < 60)); then
    echo "[reproduce] BUDGET_SECONDS=$BUDGET_SECONDS leaves $PRIM_SECONDS s for the primitives (< 60): stopping after the benches"
    touch "$OUT_DIR/DONE"
    exit 0
  fi
  echo "[reproduce] primitives get $PRIM_SECONDS s of BUDGET_SECONDS=$BUDGET_SECONDS"
fi
common=(--num-envs "$NUM_ENVS" --log-dir "$OUT_DIR/runs" --run-name pipeline $EXTRA)
# set_aside DIR FLAGS: a training anew (FLAGS without --resume) in a reused OUT_DIR moves DIR's earlier
# checkpoints aside to DIR.before-<time>, which the trainers would otherwise refuse (the earlier
# run's highest model_<it>.pt would stay the latest checkpoint beside the new run's)
set_aside() {
  if [[ " $2 " != *" --resume "* ]] && has_checkpoint "$1"; then
    local old="$1.before-$(date +%Y%m%d-%H%M%S)"
    mv "$1" "$old" && echo "[reproduce] $1: an earlier training's checkpoints, moved aside to $old (--resume continues one instead)"
  fi
}
pids=()
for t in $TASKS; do
  for ((i = 0; i < NSUB[$t]; i++)); do
    its=${PRIM_ITERS[$i]:--}
    [[ -n "${COPY_OF[$i]:-}" ]] && { echo "[reproduce] $t sub-task $i: not trained, a copy of sub-task ${COPY_OF[$i]} (PRIM_COPY)"; continue; }
    [[ "$its" == 0 ]] && { echo "[reproduce] $t sub-task $i: not trained (PRIM_ITERATIONS), its checkpoint is kept"; continue; }
    [[ "$its" == "-" ]] && its=$MAX_ITERATIONS
    own="PRIM_EXTRA_$i"
    set_aside "$OUT_DIR/runs/$t/pipeline/subtask_$i" "$EXTRA $PRIM_EXTRA ${!own:-}"
    python train/primitive.py --task "$t" --subtask "$i" --max-iterations "$its" \
      --max-seconds "$PRIM_SECONDS" --save-interval "$PRIM_SAVE_INTERVAL" "${common[@]}" $PRIM_EXTRA ${!own:-} \
      > "$OUT_DIR/logs/${t}_primitive_$i.log" 2>&1 &
    pids+=($!)
  done
done
fail=0
for p in "${pids[@]}"; do wait "$p" || fail=1; done
[[ $fail == 0 ]] || { echo "[reproduce] a primitive training failed (see $OUT_DIR/logs)"; exit 1; }
for t in $TASKS; do
  for i in "${!COPY_OF[@]}"; do
    python -c "import sys; from l2r_warp.cli import copy_primitive; copy_primitive(*sys.argv[1:2], *map(int, sys.argv[2:4]), sys.argv[4])" \
      "$OUT_DIR/runs/$t/pipeline" "$i" "${COPY_OF[$i]}" "subtask_${COPY_OF[$i]} (PRIM_COPY)"
    echo "[reproduce] $t sub-task $i: a copy of sub-task ${COPY_OF[$i]}"
  done
done
if [[ "${STOP_AFTER:-}" == primitives ]]; then
  touch "$OUT_DIR/DONE"
  echo "[reproduce] STOP_AFTER=primitives: done after the primitives: $OUT_DIR"
  exit 0
fi

if ((SCHED_SECONDS == 0)); then
  echo "[reproduce] SCHED_SECONDS=0: no scheduler; the comparison has the heuristic and the primitives"
else
  pids=()
  for t in $TASKS; do
    set_aside "$OUT_DIR/runs/$t/pipeline/scheduler" "$EXTRA $SCHED_EXTRA"
    python train/scheduler.py --task "$t" --primitives "$OUT_DIR/runs/$t/pipeline" --max-iterations "$MAX_ITERATIONS" \
      --max-seconds "$SCHED_SECONDS" --save-interval 20 "${common[@]}" $SCHED_EXTRA > "$OUT_DIR/logs/${t}_scheduler.log" 2>&1 &
    pids+=($!)
  done
  for p in "${pids[@]}"; do wait "$p" || fail=1; done
  [[ $fail == 0 ]] || { echo "[reproduce] a scheduler training failed (see $OUT_DIR/logs)"; exit 1; }
fi

dev=()
[[ "$EXTRA" == *"--device cpu"* ]] && dev=(--device cpu)
[[ -n "$EVAL_SECONDS" ]] && dev+=(--seconds "$EVAL_SECONDS")
{
  echo "# Results $(date -u +%Y-%m-%d), $CARD"
  echo
  echo "\`TASKS=\"$TASKS\" NUM_ENVS=$NUM_ENVS PRIM_SECONDS=$PRIM_SECONDS PRIM_ITERATIONS=\"${PRIM_ITERATIONS:-}\" SCHED_SECONDS=$SCHED_SECONDS EPISODES=$EPISODES SEEDS=\"$SEEDS\" EXTRA=\"$EXTRA\" PRIM_EXTRA=\"$PRIM_EXTRA\" SCHED_EXTRA=\"$SCHED_EXTRA\" bash scripts/reproduce.sh\`"
  echo "(every primitive of these tasks trained at the same time on the one card, then the schedulers; S is the median over seeds of the per-seed median over episodes)"
} > "$OUT_DIR/RESULTS.md"
for t in $TASKS; do
  run="$OUT_DIR/runs/$t/pipeline"
  # shellcheck disable=SC2086
  python scripts/compare.py --task "$t" --policy "$run" --episodes "$EPISODES" --seeds $SEEDS "${dev[@]}" ${COMPARE_EXTRA:-} \
    --json "$run/compare.json" --markdown "$run/compare.md" > "$OUT_DIR/logs/${t}_compare.log" 2>&1
  cat "$run/compare.md"
  { echo; echo "## $t"; echo; cat "$run/compare.md"; } >> "$OUT_DIR/RESULTS.md"
done
touch "$OUT_DIR/DONE"  # for pollers of a background run
echo "[reproduce] done: $OUT_DIR"
