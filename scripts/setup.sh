#!/usr/bin/env bash
# Create .venv and install nao-duet with its test tools (2-4 minutes; each step says
# what it does and how long it usually takes). The CPU build of torch goes first: a
# plain "torch" requirement would otherwise pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
start=$SECONDS
step() { printf 'setup [%3d s] %s\n' "$((SECONDS - start))" "$*"; }
if [ -x .venv/bin/python ]; then
    step "reusing .venv"
else
    step "creating .venv (a few seconds)"
    "$PYTHON" -m venv .venv
fi
step "upgrading pip (about 10 s)"
.venv/bin/python -m pip install -q --upgrade pip
# TORCH_INDEX_URL (e.g. https://download.pytorch.org/whl/cpu) where pip's own
# configuration does not already provide the CPU build.
step "installing torch 2.13.0, CPU build (the longest step: about 1 min, more to download it)"
.venv/bin/python -m pip install -q torch==2.13.0 ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"}
step "installing nao-duet and its test tools: numpy, scipy, matplotlib, pytest... (about 1 min)"
.venv/bin/python -m pip install -q -e '.[dev]'
# The balance stage's kernels compile on the first guard built (numba caches them beside
# robot/guard_kernels.py): here, rather than in a first run while a robot waits.
step "compiling the balance stage's kernels (about 30 s; later runs load them in about 1 s)"
.venv/bin/python -c "
import numpy as np
from nao_duet.robot.joints import NAO_V6
from nao_duet.robot.safety import SafetyFilter
from nao_duet.robot.balance_guard import GuardConfig
SafetyFilter(np.array(NAO_V6.posture('StandInit')), NAO_V6.cycle_time, guard=GuardConfig())
"
step "done; next: .venv/bin/nao-duet run launch/dry_run.toml (about 30 s)"
