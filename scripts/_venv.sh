# Sourced by the scripts here: make sure the project's .venv holds polsearch with the given extras.
# Usage: ensure_venv ROOT [extras]   e.g. ensure_venv "$root" dev
# pip runs only when the venv is missing or what it was installed from changed: the stamp
# .venv/polsearch-install.stamp holds the hash of pyproject.toml, of the venv's pyvenv.cfg (its
# Python) and of the C sources the install compiles, and the extras installed (the install is
# editable, so changes to the Python code itself need none).
ensure_venv() {
    local root="$1" extras="${2:-}" spec="$1"
    [ -n "$extras" ] && spec="$1[$extras]"
    local stamp="$root/.venv/polsearch-install.stamp" source_id
    [ -x "$root/.venv/bin/python" ] || python3 -m venv "$root/.venv" || return 1
    source_id="$(cd "$root" && cat pyproject.toml .venv/pyvenv.cfg $(find . \( -name .venv -o -name .git -o -name build \
        -o -name node_modules \) -prune -o -name '*.c' -print | sort) 2>/dev/null | sha256sum | cut -d' ' -f1)"
    if [ -f "$stamp" ] && [ "$(head -n 1 "$stamp")" = "$source_id" ]; then
        # an install with extras serves a request for none; otherwise the same extras are needed
        if [ -z "$extras" ] || [ "$(sed -n 2p "$stamp")" = "$extras" ]; then
            return 0
        fi
    fi
    rm -f "$stamp"
    "$root/.venv/bin/python" -m pip install -q --disable-pip-version-check -e "$spec" || return 1
    printf '%s\n%s\n' "$source_id" "$extras" > "$stamp"
}
