#!/usr/bin/env bash
# Installs everything (scripts/install.sh) and runs the main job: a short primitive training
# on the default task (car-leg-stairs, sub-task 0) with 4096 worlds on a GPU when one is
# present, else 8 worlds and small networks on the CPU. Extra arguments go to train/primitive.py.
set -euo pipefail
source "$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/install.sh"
if python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  args=(--num-envs 4096 --max-iterations 100)
else
  args=(--num-envs 8 --max-iterations 3 --small --device cpu)
fi
python train/primitive.py "${args[@]}" "$@"
