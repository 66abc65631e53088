#!/usr/bin/env bash
# The main job on the embedded default: the synthetic scenes, on the CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/filterkit reproduce --out runs/main "$@"
