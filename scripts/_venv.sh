# Sourced by the scripts here: make sure .venv exists and holds polsearch with the given extras.
# Usage: ensure_venv [extras]   e.g. ensure_venv dev
ensure_venv() {
    local spec="."
    [ -n "${1:-}" ] && spec=".[$1]"
    [ -x .venv/bin/python ] || python3 -m venv .venv
    .venv/bin/python -m pip install -q --disable-pip-version-check -e "$spec"
}
