#!/usr/bin/env bash
# Installs everything (scripts/install.sh) and runs the test suite on Warp's CPU backend.
set -euo pipefail
source "$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/install.sh"
python -m pytest -q tests "$@"
