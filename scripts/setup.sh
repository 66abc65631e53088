#!/usr/bin/env bash
# Creates (or reuses) the virtual environment .venv and installs filterkit with its test extras into it.
# Re-installs only when pyproject.toml, setup.py or scripts/constraints.txt (the fixed versions of the libraries) changed
# since the last install.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if [ ! -x .venv/bin/python ]; then
  echo "creating .venv with $PYTHON"
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.filterkit-installed
want=$(cat pyproject.toml setup.py scripts/constraints.txt | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ] || ! .venv/bin/python -c "import filterkit" 2>/dev/null; then
  echo "installing filterkit and its dependencies into .venv (the first time takes a few minutes)"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check "setuptools>=68" wheel
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-build-isolation \
    -c scripts/constraints.txt -e ".[test]"
  echo "$want" > "$stamp"
fi
