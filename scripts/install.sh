#!/usr/bin/env bash
# Installs l2r-warp and its pinned dependencies into ./.venv (or the active virtual
# environment), from scratch if needed. Sourced by quickstart.sh and test.sh.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
if [[ -z "${VIRTUAL_ENV:-}" ]]; then
  [[ -x .venv/bin/python ]] || python3 -m venv .venv
  # shellcheck disable=SC1091
  source .venv/bin/activate
fi
python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
# torch first: an already installed torch (e.g. a CUDA build) is kept; otherwise 2.13.0
python -c "import torch" 2>/dev/null || python -m pip install -q "torch==2.13.0"
python -m pip install -q -e ".[test]"
export WARP_CACHE_PATH="${WARP_CACHE_PATH:-$root/.warp_cache}"
