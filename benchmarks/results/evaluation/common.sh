# Sourced by the run_*.sh scripts: the repository root, the real run's protocol ($R), the CLI ($S), a logged run.
cd "$(dirname "${BASH_SOURCE[0]}")/../../.."
R="--results-dir runs/evaluation --eval-freq 10000 --eval-episodes 5 --workers 1"
S="python -m sb3_grcpo.experiments"
run() { echo "=== $(date -u +%H:%M:%S) $*"; "$@"; echo "=== $(date -u +%H:%M:%S) rc=$?"; }
