#!/usr/bin/env bash
# Create .venv if needed, install polsearch with its test extras, run the test suite.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
. "$root/scripts/_venv.sh"
ensure_venv "$root" dev
cd "$root"
exec .venv/bin/python -m pytest "$@"
