#!/usr/bin/env bash
# Start, or resume, the two tuning workers of the superseded protocol
# (ablations/tuning-equal-2026.toml; its successor runs by `railbench tune halving`): one
# per core, one shared SQLite storage, detached (they outlive the shell that starts them). A worker
# already running (its pid file names a live process) is left alone. Rerun after a
# session ended: finished trials are kept, a dead worker's trial is failed and retried in
# its own directory (its finished runs kept, its unfinished one resumed from its
# checkpoint).
#
#   TREE=/work/tune-tree PY=/work/tune-venv/bin/python RUNS=/work/tuning-runs \
#       scripts/tune_workers.sh
#
# TREE is a clean checkout (git worktree) of the commit to run, so every run records it.
# On a fresh machine, first put the committed state back:
#   railbench tune restore --state results/tuning/equal-2026/state --runs "$RUNS"
# and before a session ends, commit it again:
#   railbench tune snapshot --storage "sqlite:///$RUNS/tuning.db" --runs "$RUNS" \
#       --state results/tuning/equal-2026/state
#
# On a cluster (docs/usage.md, "On a cluster"), each node starts its own workers on one
# PostgreSQL database, with worker indices no other node uses:
#   STORAGE=postgresql://railbench@DBHOST:5432/tuning WORKERS="2 3" scripts/tune_workers.sh
set -euo pipefail
TREE=${TREE:-/work/tune-tree}
PY=${PY:-/work/tune-venv/bin/python}
RUNS=${RUNS:-/work/tuning-runs}
METHODS=${METHODS:-rail ddpg-her-bc bc gail}
STORAGE=${STORAGE:-sqlite:///$RUNS/tuning.db}
WORKERS=${WORKERS:-0 1}
mkdir -p "$RUNS"
if [ -n "$(git -C "$TREE" status --porcelain --untracked-files=no)" ]; then
    echo "error: $TREE has uncommitted changes; runs must come from a clean commit" >&2
    exit 2
fi
first=1
for k in $WORKERS; do
    pid_file="$RUNS/worker-$k.pid"
    if [ -f "$pid_file" ] && kill -0 "$(cat "$pid_file")" 2>/dev/null; then
        echo "worker $k is running (pid $(cat "$pid_file"))"
        continue
    fi
    # shellcheck disable=SC2086  # METHODS is a list of words
    (cd "$TREE" && MUJOCO_GL=disable OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH="$TREE" \
        setsid nohup "$PY" -m benchmark.cli tune work --protocol ablations/tuning-equal-2026.toml \
        --storage "$STORAGE" --out "$RUNS" --worker "$k" \
        --methods $METHODS >> "$RUNS/worker-$k.log" 2>&1 < /dev/null & echo $! > "$pid_file")
    echo "worker $k started (pid $(cat "$pid_file")), log $RUNS/worker-$k.log"
    # Apart: the first opens (or creates) each study before the second looks.
    if [ "$first" = 1 ]; then first=0; sleep 20; fi
done
