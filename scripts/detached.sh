#!/usr/bin/env bash
# Runs the whole method (scripts/reproduce.sh) on a GPU machine that a caller reaches only by short
# commands and that may be taken back (a lent or preemptible machine, a cluster node): `run`
# starts it detached (setsid) and returns at once; `poll SECONDS` waits for it at most that long,
# prints each training's progress, and once it is done copies what should leave the machine into
# $COLLECT: compact checkpoints (resumable with --resume; export_onnx.py makes the ONNX hierarchy
# from them), the compare tables, the logs and the Warp kernel cache (which spares the next
# machine of the same GPU architecture its ~2-minute compile); it also says how many CUDA modules
# this machine had to compile.
#
#   RES=/tmp/res TASKS=car-leg-stairs PRIM_SECONDS=900 bash scripts/detached.sh run
#   RES=/tmp/res bash scripts/detached.sh poll 480     # again until it prints "[detached] done"
#
# Settings (environment): RES (working directory, default /tmp/l2r-detached: reproduce.sh's
# OUT_DIR), COLLECT (where poll copies the results, default $OUT if set, else $RES/collect),
# WCACHE_TAR (a .tar.xz of a Warp kernel cache, unpacked into $WARP_CACHE_PATH before anything
# compiles, when the file exists), SEED_RUN (a run directory whose subtask_<i>/ checkpoints, not its scheduler/, are copied
# into the pipeline first, e.g. for PRIM_ITERATIONS="0 -" with --resume), DIAG_SUBTASK (a sub-task
# index: that primitive is also evaluated from its own segment's start, e.g. 1 for the stairs
# walker), MID_CHECKPOINTS (scheduler iterations, e.g. "15 30": each model_<it>.pt is also evaluated
# as a hierarchy, hierarchy_model_<it>.json, and comes home compact beside the latest, so a longer
# training can be judged against its earlier checkpoints), EXPORT (1: export the hierarchy to ONNX
# after compare, the default), PARTIAL (1: a poll
# that ends before the run also packs the latest checkpoints so far, partial_<dir>.tgz, with the logs and
# the results finished so far in partial_small.tgz, and prints those results), and every
# setting of scripts/reproduce.sh (TASKS names one task here; STOP_AFTER=primitives; SCHED_SECONDS=0: the
# primitives and their comparison with the heuristic, no scheduler; neither exports a hierarchy).
set -uo pipefail
cd "$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
RES=${RES:-/tmp/l2r-detached}
verb=${1:-}
cuda_binaries() { find "$WARP_CACHE_PATH" \( -name '*.cubin' -o -name '*.ptx' \) 2>/dev/null | sort; }
pack_small() {  # pack_small FILE: the logs and every small result so far (JSON, markdown) in one tarball
  tar -czf "$1" -C "$RES" logs detached.log $(cd "$RES" && ls -d runs/*/pipeline/*.json runs/*/pipeline/*.md \
    runs/*/pipeline/*/*.json 2>/dev/null) 2>/dev/null
}
results() {  # print what has been measured so far: the compare table, the diagnostic and MID_CHECKPOINTS evaluations' medians
  [[ -n "$1" && -f "$1/compare.md" ]] && cat "$1/compare.md"
  for j in "$1"/diag_subtask_*.json "$1"/hierarchy_model_*.json; do
    [[ -f "$j" ]] && python -c "import json,sys; d=json.load(open(sys.argv[1])); print('[detached] eval', sys.argv[1].rsplit('/',1)[-1], \
'median S', d['median_S'], 'std across seeds', d['std_S_across_seeds'], 'per seed', {k: v['median_S'] for k, v in d['seeds'].items()}, 'mean S', d.get('mean_S'))" "$j"
  done
}
pack_dirs() {  # pack_dirs SRC PREFIX: one $COLLECT/PREFIX<dir>.tgz per directory under SRC (each under 16 MB)
  for d in "$1"/*/; do
    [[ -d "$d" ]] && tar -czf "$COLLECT/$2$(basename "$d").tgz" -C "$1" "$(basename "$d")"
  done
}

if [[ "$verb" == run ]]; then
  [[ -e "$RES/STARTED" ]] && { echo "[detached] $RES already holds a run (remove it first)" >&2; exit 2; }
  read -r -a tasks <<< "${TASKS:-car-leg-stairs}"
  ((${#tasks[@]} == 1)) || { echo "[detached] TASKS must name one task, got '${TASKS:-}'" >&2; exit 2; }
  for it in ${MID_CHECKPOINTS:-}; do
    [[ "$it" =~ ^(0|[1-9][0-9]*)$ ]] || { echo "[detached] MID_CHECKPOINTS entries must be integers >= 0, got '$it'" >&2; exit 2; }
  done
  mkdir -p "$RES"
  if [[ -n "${WCACHE_TAR:-}" && -f "$WCACHE_TAR" ]]; then
    [[ -n "${WARP_CACHE_PATH:-}" ]] || { echo "[detached] WCACHE_TAR needs WARP_CACHE_PATH" >&2; exit 2; }
    mkdir -p "$WARP_CACHE_PATH" && tar -xJf "$WCACHE_TAR" -C "$WARP_CACHE_PATH" && echo "[detached] kernel cache unpacked"
  fi
  # CUDA binaries already cached: poll reports how many this machine had to compile on top
  [[ -n "${WARP_CACHE_PATH:-}" ]] && cuda_binaries > "$RES/cache_before"
  if [[ -n "${SEED_RUN:-}" ]]; then
    # its primitives only: a scheduler/ beside the new scheduler's checkpoints would be the latest one
    ls -d "$SEED_RUN"/subtask_* > /dev/null 2>&1 || { echo "[detached] SEED_RUN $SEED_RUN has no subtask_<i>/" >&2; exit 2; }
    mkdir -p "$RES/runs/${tasks[0]}/pipeline" && cp -a "$SEED_RUN"/subtask_* "$RES/runs/${tasks[0]}/pipeline/"
  fi
  date +%s > "$RES/STARTED"
  export TASKS="${tasks[0]}" OUT_DIR="$RES" BENCH=${BENCH:-0} PYTHONUNBUFFERED=1
  setsid nohup bash -c '
    t=$TASKS; run=$OUT_DIR/runs/$t/pipeline
    bash scripts/reproduce.sh; rc=$?
    if [[ -n "${DIAG_SUBTASK:-}" ]]; then
      python scripts/evaluate.py --task "$t" --policy "$run" --mode primitive --subtask "$DIAG_SUBTASK" \
        --start-subtask "$DIAG_SUBTASK" --episodes "${EPISODES:-64}" --seeds ${SEEDS:-0 1 2} --json "$run/diag_subtask_$DIAG_SUBTASK.json" \
        > "$OUT_DIR/logs/diag.log" 2>&1 || echo "[detached] the diagnostic evaluation failed"
    fi
    for it in ${MID_CHECKPOINTS:-}; do
      python scripts/evaluate.py --task "$t" --policy "$run" --mode hierarchy --scheduler-checkpoint "$it" \
        --episodes "${EPISODES:-64}" --seeds ${SEEDS:-0 1 2} ${EVAL_SECONDS:+--seconds "$EVAL_SECONDS"} --json "$run/hierarchy_model_$it.json" \
        > "$OUT_DIR/logs/hierarchy_model_$it.log" 2>&1 || echo "[detached] the evaluation of scheduler model_$it failed"
    done
    if [[ $rc == 0 && "${EXPORT:-1}" == 1 && "${STOP_AFTER:-}" != primitives && "${SCHED_SECONDS:-}" != 0 ]]; then
      python scripts/export_onnx.py --task "$t" --run "$run" --hierarchy > "$OUT_DIR/logs/export.log" 2>&1 || rc=3
    fi
    python scripts/compact_checkpoint.py "$run" "$OUT_DIR/compact" > "$OUT_DIR/logs/compact.log" 2>&1
    for it in ${MID_CHECKPOINTS:-}; do
      [[ -f "$run/scheduler/model_$it.pt" ]] && python -c "import sys; from l2r_warp.runner import compact_checkpoint; \
compact_checkpoint(sys.argv[1], sys.argv[2], copy_compact=True)" "$run/scheduler/model_$it.pt" "$OUT_DIR/compact/scheduler/model_$it.pt" \
        >> "$OUT_DIR/logs/compact.log" 2>&1
    done
    [[ -n "${WARP_CACHE_PATH:-}" && -d "$WARP_CACHE_PATH" ]] && tar -cJf "$OUT_DIR/wcache.tar.xz" -C "$WARP_CACHE_PATH" .
    echo $rc > "$OUT_DIR/ALLDONE"' > "$RES/detached.log" 2>&1 < /dev/null &
  echo "[detached] started ${tasks[0]} in $RES (log: $RES/detached.log)"
  exit 0
fi

if [[ "$verb" == poll ]]; then
  limit=${2:-480}
  [[ "$limit" =~ ^[0-9]+$ ]] || { echo "[detached] poll SECONDS must be an integer, got '$limit'" >&2; exit 2; }
  [[ -e "$RES/STARTED" ]] || { echo "[detached] nothing started in $RES" >&2; exit 2; }
  t0=$(date +%s)
  progress() {
    echo "[detached] $(( $(date +%s) - $(cat "$RES/STARTED") )) s since the start"
    for log in "$RES"/logs/*.log; do
      [[ -f "$log" ]] || continue
      # rsl-rl's iteration header, the curriculum and the action noise, and the last error, if any
      line=$(grep -aE "Learning iteration|Mean reward|terrain_scale\b|S_last|noise std|action std|Error|error:" "$log" | tail -n 6 | tr -s ' ' | paste -sd '|')
      echo "  $(basename "$log"): $line"
    done
  }
  n=0
  while [[ ! -e "$RES/ALLDONE" ]] && (( $(date +%s) - t0 < limit )); do
    sleep 10
    (( ++n % 12 == 0 )) && progress
  done
  progress
  COLLECT=${COLLECT:-${OUT:-$RES/collect}}
  mkdir -p "$COLLECT"
  run=$(ls -d "$RES"/runs/*/pipeline 2>/dev/null | head -n 1)  # run refuses more than one task
  if [[ ! -e "$RES/ALLDONE" ]]; then
    if [[ "${PARTIAL:-0}" == 1 && -n "$run" ]]; then  # the latest checkpoints so far, in case the machine is taken back
      rm -rf "$RES/partial" && python scripts/compact_checkpoint.py "$run" "$RES/partial" > /dev/null 2>&1
      pack_dirs "$RES/partial" partial_
      pack_small "$COLLECT/partial_small.tgz"  # the results finished so far, should the machine go before the end
      echo "[detached] partial checkpoints: $(ls "$COLLECT" | paste -sd ' ')"
      results "$run"
    fi
    echo "[detached] still running"; exit 0
  fi
  cp "$RES/RESULTS.md" "$COLLECT/" 2>/dev/null
  # one file per compact checkpoint, everything small in one tarball
  pack_dirs "$RES/compact" ckpt_
  pack_small "$COLLECT/small.tgz"
  # the ONNX hierarchy stays (a Tab. 5 control is ~9 MB of float32; export_onnx.py rebuilds it from the checkpoints)
  [[ -d "$run/hierarchy" ]] && echo "[detached] exported: $(cd "$run/hierarchy" && du -sh -- * | tr '\t' ' ' | paste -sd ',')"
  [[ -f "$RES/wcache.tar.xz" ]] && cp "$RES/wcache.tar.xz" "$COLLECT/"
  if [[ -f "$RES/cache_before" && -n "${WARP_CACHE_PATH:-}" ]]; then
    cuda_binaries > "$RES/cache_after"
    echo "[detached] CUDA modules compiled on this machine: $(comm -13 "$RES/cache_before" "$RES/cache_after" | wc -l)" \
      "($(wc -l < "$RES/cache_before") were in the cache at the start)"
  fi
  echo "[detached] done (rc $(cat "$RES/ALLDONE")); collected in $COLLECT: $(ls "$COLLECT" | paste -sd ' ')"
  results "$run"
  exit 0
fi

echo "usage: bash scripts/detached.sh run | poll SECONDS (settings in the header)" >&2
exit 2
