#!/usr/bin/env bash
# Installs everything (scripts/install.sh) and runs the main job: 4096 worlds on a GPU when
# one is present, else a handful on the CPU.
set -euo pipefail
source "$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/install.sh"
if python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  n=4096 steps=300
else
  n=8 steps=20
fi
# Until train/primitive.py lands (issue 4), the main job is the simulator benchmark on the
# 12-hinge quadruped: raw MJWarp step vs Simulator.step with fluid and lock kernels.
python scripts/bench.py --num-envs "$n" --steps "$steps" "$@"
