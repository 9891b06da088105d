#!/usr/bin/env bash
# Run pytest (default: the mission tests) under the BLAS/thread settings CI machines differ in:
# 1 and 2 threads, OPENBLAS_CORETYPE unset and Haswell. Bounds in tests must hold in all four
# (issue 15: size them from the spread this shows). Usage: scripts/test-matrix.sh [PYTEST ARGS]
set -uo pipefail
cd "$(dirname "$0")/.."
args=("$@")
[ ${#args[@]} -eq 0 ] && args=(tests/test_mission.py)
rc=0
for threads in 1 2; do
  for core in unset Haswell; do
    if [ "$core" = unset ]; then blas=(-u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE); else blas=(OPENBLAS_CORETYPE="$core"); fi
    echo "== threads=$threads OPENBLAS_CORETYPE=$core"
    env "${blas[@]}" OMP_NUM_THREADS="$threads" OPENBLAS_NUM_THREADS="$threads" \
      .venv/bin/python -m pytest -q -n 0 -p no:cacheprovider "${args[@]}" || rc=1
  done
done
exit $rc
