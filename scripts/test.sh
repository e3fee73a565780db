#!/usr/bin/env bash
# Create .venv if needed, install polsearch with its test extras, run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/_venv.sh
ensure_venv dev
exec .venv/bin/python -m pytest "$@"
