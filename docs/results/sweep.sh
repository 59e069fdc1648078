#!/usr/bin/env bash
# Run a list of protocol runs one after another, resumable from what is committed: a run whose
# record (docs/results/.../STATUS) says "finished" is skipped, a run whose local folder holds a
# checkpoint is resumed, and each finished run's small record is copied into docs/results and
# committed on its own.
#   bash docs/results/sweep.sh LIST RUNS_DIR [CODE_DIR]
# LIST: lines "CONFIG METHOD SEED RECORD_DIR [metaworld-eval] [pilot=PILOT]" (RECORD_DIR relative
# to the repository root, e.g. docs/results/runs; metaworld-eval: Meta-World's 50-episode evaluation
# of the final model goes into the record too, as metaworld_eval.json; pilot=PILOT[@PILOT_DIR]: the
# entry PILOT, the same training at a smaller budget, gets its record (in PILOT_DIR, default
# RECORD_DIR) from this run's state at that budget, by docs/results/pilot_from_standard.py beside
# the run, committed when it is done);
# CODE_DIR: a checkout to
# import sb3_erp from (a frozen copy, so that editing this one does not change a run under way;
# default: this checkout).
#
# Two sweeps of one list (one a core) share it: a run another live process is training (its
# folder's .lock) is skipped, and each sweep goes on to the next run nobody has.
#
# A run longer than a machine's life continues from a committed snapshot of its checkpoint:
#   bash docs/results/sweep.sh --snapshot LIST RUNS_DIR
# commits, for every unfinished run of LIST with a checkpoint in RUNS_DIR, the files a resume
# reads (checkpoint, config, run info, best models; metrics.csv is rewritten from the checkpoint)
# as RECORD_DIR/METHOD/seedK.partial.tar.gz; a sweep on another machine with no local folder for
# that run resumes from it, and the finished record's commit removes it. With --no-best the best
# models stay out of the snapshot (MT10's are ten copies of a 1.7 MB model): the resumed run saves
# a task's best model again only when the task beats its recorded best, and the record does not
# keep them either.
#   bash docs/results/sweep.sh --snapshot --no-best LIST RUNS_DIR
# Where each run of LIST stands (recorded, training here, stopped with a local checkpoint, in a
# committed snapshot, not started; steps done of its budget), changing nothing:
#   bash docs/results/sweep.sh --status LIST RUNS_DIR
set -euo pipefail
{ # read whole before it runs: editing this file under a running sweep does not change it
here=$(cd "$(dirname "$0")/../.." && pwd)
snapshot=false
best=true
status=false
if [ "${1:-}" = "--snapshot" ]; then snapshot=true; shift; fi
if [ "${1:-}" = "--status" ]; then status=true; shift; fi
if $snapshot && [ "${1:-}" = "--no-best" ]; then best=false; shift; fi
list=$1
if $status; then runs=$2; else runs=$(mkdir -p "$2" && cd "$2" && pwd); fi
code=${3:-$here}
in_use() {  # another live process trains this run (RunLock's .lock): a second sweep of the list skips it
  [ -f "$1/.lock" ] || return 1
  PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}" python -c \
    'import sys; from sb3_erp.experiments.run_folder import RunLock; sys.exit(0 if RunLock(sys.argv[1]).in_use() else 1)' "$1"
}
steps() {  # "N of M steps" (and episodes): a run folder's checkpoint against its config's budget
  PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}" python -c '
import sys, pathlib, yaml
from sb3_erp.common.checkpoint import read_checkpoint
folder = pathlib.Path(sys.argv[1])
data = read_checkpoint(folder / "checkpoint.ckpt")["data"]
config = yaml.safe_load((folder / "config.yml").read_text())
parts = [f"{data[key]:,} of {config[budget]:,} {unit}" for key, budget, unit in
         (("num_timesteps", "n_timesteps", "steps"), ("num_episodes", "n_episodes", "episodes")) if config.get(budget)]
print(", ".join(parts))' "$1"
}
commit() {  # message, paths: retried, as two sweeps may commit at once
  local message=$1; shift
  for _ in 1 2 3 4 5 6 7 8 9 10; do
    if (cd "$here" && git add -A "$@" && git commit -q -m "$message" -- "$@"); then return 0; fi
    sleep 5
  done
  return 1
}
while read -r config method seed record extra; do
  [ -z "$config" ] || [ "${config:0:1}" = "#" ] && continue
  dest="$here/$record/$method/seed$seed"
  out="$runs/$method/seed$seed"
  partial="$dest.partial.tar.gz"
  if $status; then
    if [ "$(cat "$dest/STATUS" 2>/dev/null)" = "finished" ]; then
      echo "$method seed $seed: recorded"
    elif [ -f "$out/checkpoint.ckpt" ]; then
      if in_use "$out"; then where="training here"; else where="stopped, local checkpoint"; fi
      echo "$method seed $seed: $where, $(steps "$out")"
    elif in_use "$out"; then
      echo "$method seed $seed: training here, no checkpoint yet"
    elif [ -f "$partial" ]; then
      unpacked=$(mktemp -d) && tar -xzf "$partial" -C "$unpacked" checkpoint.ckpt config.yml
      echo "$method seed $seed: committed snapshot, $(steps "$unpacked")"
      rm -rf "$unpacked"
    elif [ -f "$out/config.yml" ]; then
      echo "$method seed $seed: stopped, no checkpoint yet"
    else
      echo "$method seed $seed: not started"
    fi
    continue
  fi
  if [ "$(cat "$dest/STATUS" 2>/dev/null)" = "finished" ]; then continue; fi
  if $snapshot; then
    [ -f "$out/checkpoint.ckpt" ] || continue
    mkdir -p "$(dirname "$dest")"
    files=(checkpoint.ckpt config.yml run_info.json)
    if $best && [ -d "$out/best" ]; then files+=(best); fi
    tar -czf "$partial.tmp" -C "$out" "${files[@]}" && mv "$partial.tmp" "$partial"
    commit "Run snapshot: $method seed $seed ($record), to resume on another machine" "$partial"
    echo "$method seed $seed: snapshot committed"
    continue
  fi
  if in_use "$out"; then echo "$method seed $seed: being trained by another process ($out/.lock), skipped"; continue; fi
  if [ ! -e "$out" ] && [ -f "$partial" ]; then
    mkdir -p "$out" && tar -xzf "$partial" -C "$out"
    echo "$method seed $seed: resumed from the committed snapshot"
  fi
  if [ -f "$out/checkpoint.ckpt" ] || [ -f "$out/config.yml" ]; then
    args=(--resume "$out")
  else
    args=(--config "$config" --method "$method" --seed "$seed" --out "$out")
  fi
  pilot=""
  for word in ${extra:-}; do case "$word" in pilot=*) pilot=${word#pilot=} ;; esac; done
  pilot_record=$record
  if [[ "$pilot" == *@* ]]; then pilot_record=${pilot#*@}; pilot=${pilot%%@*}; fi
  pilot_pid=""
  if [ -n "$pilot" ] && [ "$(cat "$here/$pilot_record/$pilot/seed$seed/STATUS" 2>/dev/null)" != "finished" ]; then
    echo "$(date -u '+%F %T') $pilot seed $seed: from $method seed $seed's state at its budget"
    (
      cd "$code" && PYTHONPATH="$code" python "$here/docs/results/pilot_from_standard.py" "$out" "$pilot" "$seed" \
        "$runs/$pilot-from-standard/seed$seed" "$here/$pilot_record" --config "$config" &&
        commit "Pilot record: $pilot seed $seed ($pilot_record), $method seed $seed's state at the pilot's budget" \
          "$here/$pilot_record/$pilot/seed$seed"
    ) &
    pilot_pid=$!
  fi
  echo "$(date -u '+%F %T') $method seed $seed: ${args[*]}"
  if ! (cd "$code" && PYTHONPATH="$code" python -m sb3_erp.experiments.cli train "${args[@]}" --no-progress); then
    if in_use "$out"; then  # another sweep took the run between the check and the start
      [ -z "$pilot_pid" ] || { pkill -P "$pilot_pid" 2>/dev/null; kill "$pilot_pid" 2>/dev/null; } || true
      echo "$method seed $seed: taken by another process, skipped"; continue
    fi
    echo "$method seed $seed failed"; exit 1
  fi
  if [ -n "$pilot_pid" ]; then wait "$pilot_pid" || echo "$pilot seed $seed: no record from $method seed $seed"; fi
  [ -f "$out/final_model.zip" ] || { echo "$method seed $seed did not finish"; exit 1; }
  mkdir -p "$dest"
  gzip -9 -c "$out/metrics.csv" > "$dest/metrics.csv.gz"
  cp "$out/config.yml" "$out/run_info.json" "$dest/"
  if [[ " ${extra:-} " == *" metaworld-eval "* ]]; then
    (cd "$code" && PYTHONPATH="$code" python -c "import sys, pathlib; from sb3_erp.experiments.metaworld_report import evaluate_run; evaluate_run(pathlib.Path(sys.argv[1]))" "$out")
    cp "$out/metaworld_eval.json" "$dest/"
  fi
  echo finished > "$dest/STATUS"
  if [ -e "$partial" ] || (cd "$here" && git ls-files --error-unmatch "$partial" >/dev/null 2>&1); then
    rm -f "$partial"
    commit "Protocol record: $method seed $seed ($record)" "$dest" "$partial"
  else
    commit "Protocol record: $method seed $seed ($record)" "$dest"
  fi
  echo "$(date -u '+%F %T') $method seed $seed: recorded"
done < "$list"
exit
}
