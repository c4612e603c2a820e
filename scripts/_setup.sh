# Sourced by scripts/serve.sh and scripts/test.sh: make .venv with kuka-lab installed.
# Idempotent and quick once done; reinstalls when pyproject.toml changes.
#   $1: the pip extra to install ("" for the app, "test" for the test suite)
kuka_setup_venv() {
    local extra="${1:-}"
    if [ ! -x .venv/bin/python ]; then
        local python
        python=$(command -v python3.11 || command -v python3)
        "$python" -m venv .venv
    fi
    local spec="." stamp=.venv/.kuka-lab-installed
    if [ -n "$extra" ]; then
        spec=".[${extra}]"
        stamp="${stamp}-${extra}"
    fi
    if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
        .venv/bin/python -m pip install --quiet --disable-pip-version-check -e "$spec"
        touch "$stamp"
    fi
}
