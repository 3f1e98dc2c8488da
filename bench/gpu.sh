#!/usr/bin/env bash
# The GPU check in one short run (docs/encoder.md, "GPU"): installs what it needs from pip into
# /tmp/ovsg-gpu-venv unless a python with CUDA torch and open_clip is at hand ($PYTHON), prints the
# machine, then every figure of bench/gpu.py (extra arguments are passed on). A few minutes on an H100.
set -euo pipefail
cd "$(dirname "$0")/.."
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
PY=${PYTHON:-python3}
if ! "$PY" -c "import torch, open_clip, open3d, numba; assert torch.cuda.is_available()" 2>/dev/null; then
  VENV=/tmp/ovsg-gpu-venv
  python3 -m venv "$VENV"
  PY=$VENV/bin/python
  # torch pinned as the Makefile pins it: an unpinned one pulls other CUDA wheels.
  "$PY" -m pip install -q "torch==2.14.1" "torchvision==0.29.1"
  "$PY" -m pip install -q -e ".[all,dev]"
fi
export PYTHONPATH="$PWD/services:$PWD/clients/python:$PWD" OMP_NUM_THREADS=4
exec "$PY" bench/gpu.py "$@"
