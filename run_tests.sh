#!/usr/bin/env bash
# Set up (if needed), build (if sources changed) and run the whole test suite.
#   ./run_tests.sh [pytest args...]     e.g. ./run_tests.sh -k lockstep -x
set -euo pipefail
cd "$(dirname "$0")"
# shellcheck source=scripts/k4env.sh
. scripts/k4env.sh
k4_setup
# Fast DDS shared-memory files that killed processes leave are removed per domain by the
# project's own cleaner (k4_formation_msgs_py.isolation.clean_shm: each test's domain lease
# cleans its domain); the wheels' `fastdds shm clean` removes none of them (measured).
k4_log "running the tests: python3 -m pytest $*"
exec python3 -m pytest "$@"
