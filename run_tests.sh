#!/usr/bin/env bash
# Set up (if needed), build (if sources changed) and run the whole test suite.
#   ./run_tests.sh [pytest args...]     e.g. ./run_tests.sh -k lockstep -x
set -euo pipefail
cd "$(dirname "$0")"
# shellcheck source=scripts/k4env.sh
. scripts/k4env.sh
k4_setup
# Shared-memory files of processes killed earlier can disturb new participants: clean first.
fastdds shm clean >/dev/null 2>&1 || true
k4_log "running the tests: python3 -m pytest $*"
rc=0
python3 -m pytest "$@" || rc=$?
# Tests that killed nodes with SIGKILL may leave Fast DDS shared-memory files behind.
fastdds shm clean >/dev/null 2>&1 || true
exit "$rc"
