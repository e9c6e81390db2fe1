#!/usr/bin/env bash
# Installs everything (scripts/install.sh) and runs the test suite on Warp's CPU backend.
set -euo pipefail
source "$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/install.sh"
# one pytest worker per core, at most 4 (TEST_WORKERS overrides; 0: no workers, one process): the
# CPU backend runs a simulation on one core, and most of the suite's time is simulation
workers=${TEST_WORKERS:-$(python -c "import os; print(min(4, os.cpu_count() or 1))")}
[[ "$workers" =~ ^[0-9]+$ ]] || { echo "test.sh: TEST_WORKERS must be a whole number, got '$workers'" >&2; exit 2; }
python -m pytest -q -n "$workers" --dist worksteal tests "$@"
