#!/usr/bin/env bash
# Set up (if needed), build (if sources changed) and run the whole test suite.
#   ./run_tests.sh [pytest args...]     e.g. ./run_tests.sh -k lockstep -x
set -euo pipefail
cd "$(dirname "$0")"
# shellcheck source=scripts/k4env.sh
. scripts/k4env.sh
k4_setup
# The tests' own runs of run_formation.sh and ros2run.sh skip the set-up check (0.2 s of CPU
# each, about 90 of them): the session's set-up holds, since nothing edits src/ meanwhile.
export K4_READY="$K4_ROOT"
# Bytecode caches (__pycache__/, ignored by git) even where PYTHONDONTWRITEBYTECODE is set, as
# on this machine: each worker otherwise compiled every test module again (collecting the
# suite: 3.0 s of CPU without, 1.9 s with).
unset PYTHONDONTWRITEBYTECODE
# Fast DDS shared-memory files that killed processes leave are removed per domain by the
# project's own cleaner (k4_formation_msgs_py.isolation.clean_shm: each test's domain lease
# cleans its domain); the wheels' `fastdds shm clean` removes none of them (measured).
# In parallel (pytest-xdist): one worker per core and one more; K4_TEST_WORKERS=N to choose,
# 0 for none.  The tests marked `realtime` (they judge real-time loops) run in one xdist
# group, one at a time, beside the others (conftest.py): the extra worker fills their waits.
# Every worker claims its own DDS domain (tests/conftest.py). Arguments that choose
# themselves (-n, --dist, -p no:xdist) or need one process (--pdb, -s) run as given.
case "${K4_TEST_WORKERS:-}" in
  ''|*[!0-9]*) [ -z "${K4_TEST_WORKERS:-}" ] || {
      k4_log "error: K4_TEST_WORKERS=$K4_TEST_WORKERS: a number of workers (0: one process)"
      exit 2; } ;;
esac
workers=(-n "${K4_TEST_WORKERS:-$(($(nproc) + 1))}" --dist loadgroup)
for a in "$@"; do
  case "$a" in -n*|--numprocesses*|--dist*|no:xdist|--pdb|-s) workers=() ;; esac
done
[ "${K4_TEST_WORKERS:-}" = 0 ] && workers=()
k4_log "running the tests: python3 -m pytest ${workers[*]} $*"
exec python3 -m pytest "${workers[@]}" "$@"
