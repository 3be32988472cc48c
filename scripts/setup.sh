#!/usr/bin/env bash
# Create .venv and install nao-duet with its test tools. The CPU build of torch goes
# first: a plain "torch" requirement would otherwise pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# TORCH_INDEX_URL (e.g. https://download.pytorch.org/whl/cpu) where pip's own
# configuration does not already provide the CPU build.
.venv/bin/python -m pip install -q torch==2.13.0 ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"}
.venv/bin/python -m pip install -q -e '.[dev]'
