#!/usr/bin/env bash
# The main job on the embedded default: the synthetic scenes, on the CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/filterkit recipe check recipes/synthetic/mcds_vss.yaml
