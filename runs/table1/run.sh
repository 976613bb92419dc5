#!/usr/bin/env bash
# Runs the jobs of runs/table1/plan.tsv that are not done yet, in the plan's order: a job is
# done when the path in its "creates" column exists, and may start once every path in its
# "needs" column exists. Rerun it to go on after an interruption: training runs resume from
# their last epoch, evaluations from their journal. Two instances may run at once (the
# machine's two heavy jobs): each takes a job under a lock, so none is run twice.
#
#   runs/table1/run.sh            run jobs until none is left that can start
#   runs/table1/run.sh --status   say which jobs are done, running (with their progress bar),
#                                 ready (with the batches an interrupted run journalled) or waiting
#   runs/table1/run.sh --stop     stop every runner and the job it runs, keeping what they
#                                 made; the same as a SIGTERM or Ctrl-C to one runner
#
# A runner stops its job with SIGTERM, sent to the job's process group: a job started in the
# background by a script (nohup ... &) inherits SIGINT ignored, so Ctrl-C or SIGINT never
# reached it, and a runner killed alone left its job running. SIGTERM loses no more than the
# work in hand: an evaluation's finished batches are in its journal, a training run's epochs
# in its workdir.
#
# Run it from the root of a detached worktree of the commit the results are to record, with
# that worktree's venv on PATH. $CORTEXMT_HOME (default ~/.cache/cortexmt) holds datasets,
# training runs, the locks and each job's log. A finished training run's record (command,
# log.csv, validation files, checkpoint hashes) is copied to runs/table1/<job>/, never over
# an earlier one; results files are written under leaderboard/submissions/ by the job itself.
set -uo pipefail

PLAN="${TABLE1_PLAN:-$(dirname "$0")/plan.tsv}"  # another plan: for the runner's own tests
H="${CORTEXMT_HOME:-$HOME/.cache/cortexmt}"
export CORTEXMT_HOME="$H" MUJOCO_GL="${MUJOCO_GL:-osmesa}" PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-osmesa}"
# A results file in the repository's main checkout counts as made (a worktree of an older
# commit lacks those committed since, and would play them again): TABLE1_DONE_IN names
# another folder, or none when empty.
DONE_IN="${TABLE1_DONE_IN-$(git -C "$(dirname "$0")" worktree list --porcelain 2>/dev/null | sed -n '1s/^worktree //p')}"
LOCKS="$H/table1/locks"
LOGS="$H/table1/logs"
mkdir -p "$LOCKS" "$LOGS"

expand() { printf '%s' "${1//\$H/$H}"; }

made() {  # made PATH: it exists, here or (a relative path) in $DONE_IN
    [ -e "$1" ] || { [[ "$1" != /* ]] && [ -n "$DONE_IN" ] && [ -e "$DONE_IN/$1" ]; }
}

all_exist() {  # all_exist "PATH PATH ..." (- for none)
    local path
    [ "$1" = "-" ] && return 0
    for path in $(expand "$1"); do made "$path" || return 1; done
}

recorded() {  # recorded NAME: a training job's record (runs/table1/NAME/), written once it ended
    # A finished run stays done when its weights went with a $CORTEXMT_HOME that did not
    # survive: training it again would make other weights than those its record and the
    # results of its test runs name. To train it again, move its record away (lost/).
    made "$(dirname "$PLAN")/$1/checkpoints.sha256.json"
}

lock_held() {  # a lock whose process still runs
    local pid
    pid="$(cat "$LOCKS/$1/pid" 2>/dev/null)" || return 1
    kill -0 "$pid" 2>/dev/null
}

take_lock() {
    if ! mkdir "$LOCKS/$1" 2>/dev/null; then
        lock_held "$1" && return 1
        rm -rf "$LOCKS/$1"  # left by a run that died
        mkdir "$LOCKS/$1" 2>/dev/null || return 1
    fi
    echo $$ > "$LOCKS/$1/pid"
}

record_training() {  # record_training NAME COMMAND: a finished run's record in runs/table1/NAME
    local name="$1" command="$2" workdir
    workdir="$(expand "$(sed -n 's/.*--workdir \([^ ]*\).*/\1/p' <<< "$command")")"
    [ -n "$workdir" ] && [ -d "$workdir" ] || return 0
    local into
    into="$(dirname "$PLAN")/$name"
    mkdir -p "$into"
    local portable='~/.cache/cortexmt'  # as the other run records write $CORTEXMT_HOME
    [ -e "$into/command.txt" ] || printf '%s\n' "${command//\$H/$portable}" > "$into/command.txt"
    cp -n "$workdir"/log.csv "$workdir"/val.json "$workdir"/val-*.json "$into"/ 2>/dev/null  # (a): val.json
    [ -e "$into/checkpoints.sha256.json" ] || python3 - "$workdir" "$into/checkpoints.sha256.json" <<'PY'
import hashlib, json, sys
from pathlib import Path
files = sorted(Path(sys.argv[1]).glob("*.safetensors"))
hashes = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in files}
Path(sys.argv[2]).write_text(json.dumps(hashes, indent=1) + "\n")
PY
}

journalled() {  # journalled RESULTS: " (N batches journalled)" for an interrupted evaluation
    local journal
    journal="$(expand "$1").partial.sqlite"
    [ -e "$journal" ] || return 0
    python3 - "$journal" <<'PY'
import sqlite3, sys
try:
    db = sqlite3.connect(f"file:{sys.argv[1]}?mode=ro", uri=True, timeout=5)
    print(f" ({db.execute('SELECT COUNT(*) FROM batches').fetchone()[0]} batches journalled)")
except sqlite3.Error as error:
    print(f" (journal unreadable: {error})")
PY
}

progress() {  # progress NAME: " (10/360 [01:04<37:41, ...])", the last progress bar in its log
    local bar
    bar="$(tail -c 4000 "$LOGS/$1.log" 2>/dev/null | tr '\r' '\n' | grep -oE '[0-9]+/[0-9]+ \[[^]]*\]' | tail -n 1)"
    [ -n "$bar" ] && printf ' (%s)' "$bar"
}

status() {
    local name needs creates command
    while IFS=$'\t' read -r name needs creates command; do
        [[ "$name" == \#* ]] && continue
        # A job still running once its mark exists (a training run validating the epoch
        # it marks) is shown running, not done.
        if lock_held "$name"; then echo "running  $name$(progress "$name")"
        elif all_exist "$creates"; then echo "done     $name"
        elif recorded "$name"; then echo "done     $name (recorded; $creates is gone)"
        elif all_exist "$needs"; then echo "ready    $name$(journalled "$creates")"
        else echo "waiting  $name (needs $needs)"
        fi
    done < "$PLAN"
}

next_job() {  # the first ready job this process could lock, as "name<TAB>creates<TAB>command"
    local name needs creates command
    while IFS=$'\t' read -r name needs creates command; do
        [[ "$name" == \#* ]] && continue
        { all_exist "$creates" || recorded "$name"; } && continue
        all_exist "$needs" || continue
        take_lock "$name" || continue
        printf '%s\t%s\t%s\n' "$name" "$creates" "$command"
        return 0
    done < "$PLAN"
    return 1
}

any_held() {  # any_held NAME...: one of these jobs' locks is still held by a live process
    local name
    for name in "$@"; do lock_held "$name" && return 0; done
    return 1
}

stop_runners() {  # every runner holding a lock, and so its job; returns once they are gone
    local lock pid name stopped=()
    for lock in "$LOCKS"/*/; do
        name="$(basename "$lock")"
        pid="$(cat "$lock/pid" 2>/dev/null)" || continue
        kill -TERM "$pid" 2>/dev/null || continue
        echo "stopping $name (runner $pid)"
        stopped+=("$name")
    done
    [ ${#stopped[@]} -gt 0 ] || { echo "no runner is running"; return 0; }
    for _ in $(seq 600); do  # a runner releases its lock once its job has ended: 120 s
        any_held "${stopped[@]}" || return 0
        sleep 0.2
    done
    echo "still running after 120 s: ${stopped[*]}"
    return 1
}

if [ "${1:-}" = "--status" ]; then status; exit 0; fi
if [ "${1:-}" = "--stop" ]; then stop_runners; exit; fi

stopping="" job_pid=""
stop_group() {  # its group; the process alone if it has not made its group yet
    kill -TERM -- "-$1" 2>/dev/null || kill -TERM "$1" 2>/dev/null
}
stop_job() {  # the TERM or INT handler: no job is started after it; the running one is stopped
    stopping=1
    [ -n "$job_pid" ] && stop_group "$job_pid"
}
trap stop_job TERM INT

while [ -z "$stopping" ] && job="$(next_job)"; do
    name="${job%%$'\t'*}"
    job="${job#*$'\t'}"
    creates="${job%%$'\t'*}"
    planned="${job#*$'\t'}"
    command="$(expand "$planned")"
    [ -n "$stopping" ] && { rm -rf "$LOCKS/$name"; break; }  # stopped while it chose
    echo "$(date -u +%FT%TZ) start $name: $command"
    start=$(date +%s)
    # Its own process group (setsid), so that stopping it reaches every process of a
    # compound command; the runner waits in the background, where a signal interrupts it.
    setsid bash -c "$command" >> "$LOGS/$name.log" 2>&1 < /dev/null &
    job_pid=$!
    [ -n "$stopping" ] && stop_group "$job_pid"  # stopped as it started
    wait "$job_pid"
    rc=$?
    if [ -n "$stopping" ]; then  # the stop interrupted that wait: the job's own end
        wait "$job_pid"
        ended=$?
        [ $ended -eq 127 ] || rc=$ended  # 127: it had ended before the stop
    fi
    job_pid=""
    echo "$(date -u +%FT%TZ) end $name: exit $rc after $(( $(date +%s) - start )) s (log: $LOGS/$name.log)"
    [ $rc -eq 0 ] && [[ "$command" == cortexmt-train* ]] && record_training "$name" "$planned"
    rm -rf "$LOCKS/$name"
    [ -z "$stopping" ] || { echo "stopped during $name: rerun the runner to go on"; exit 143; }
    [ $rc -eq 0 ] || { echo "stopping: $name failed"; exit $rc; }
    # Else it would be taken again, and again: a plan whose mark is not what the job makes.
    all_exist "$creates" || { echo "stopping: $name exited 0 without making $(expand "$creates")"; exit 1; }
done
[ -n "$stopping" ] && { echo "stopped before starting a job"; exit 143; }
echo "$(date -u +%FT%TZ) no job left that can start"
status | grep -v '^done' || true
