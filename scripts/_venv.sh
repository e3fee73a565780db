# Sourced by the scripts here: make sure the project's .venv holds polsearch with the given extras.
# Usage: ensure_venv ROOT [extras]   e.g. ensure_venv "$root" dev
ensure_venv() {
    local root="$1" spec="$1"
    [ -n "${2:-}" ] && spec="$1[$2]"
    [ -x "$root/.venv/bin/python" ] || python3 -m venv "$root/.venv"
    "$root/.venv/bin/python" -m pip install -q --disable-pip-version-check -e "$spec"
}
