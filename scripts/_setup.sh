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
    # setup.py and the C++ source too: an editable install does not rebuild the native
    # engine by itself, and a stale one would run old code.
    if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ setup.py -nt "$stamp" ] \
        || [ kuka_core/native/engine.cpp -nt "$stamp" ]; then
        echo "kuka-lab: installing into .venv (pip install -e $spec; the first time takes a few minutes: it compiles the native engine)" >&2
        .venv/bin/python -m pip install --quiet --disable-pip-version-check -e "$spec"
        touch "$stamp"
    fi
}
