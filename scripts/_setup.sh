# Sourced by scripts/serve.sh and scripts/test.sh: make .venv with kuka-lab installed.
# Idempotent and quick once done; reinstalls when pyproject.toml, setup.py or any file the
# native engine is compiled from changes, headers included (an editable install does not
# rebuild the engine by itself, and a stale one would run old code). The list of those files
# is setup.py's `native_sources()`, read here: one list for the build and this check.
#   $1: the pip extra to install ("" for the app, "test" for the test suite)

# The files the install depends on, one a line (setup.py's native_sources(); runpy reads the
# function without calling setup()). Any Python 3 will do: it only lists files.
_kuka_sources() {
    local python=.venv/bin/python
    [ -x "$python" ] || python=$(command -v python3)
    "$python" -c 'import runpy; print("\n".join(runpy.run_path("setup.py", run_name="kuka_sources")["native_sources"]()))'
}

# True if stamp file $1 exists and is newer than everything the install depends on.
_kuka_fresh() {
    [ -f "$1" ] || return 1
    local f files
    files=$(_kuka_sources) || return 1  # (cannot tell: stale)
    for f in $files; do
        [ "$f" -nt "$1" ] && return 1
    done
    return 0
}

kuka_setup_venv() {
    local extra="${1:-}"
    if [ ! -x .venv/bin/python ]; then
        local python
        python=$(command -v python3.11 || command -v python3)
        "$python" -m venv .venv
    fi
    local base=.venv/.kuka-lab-installed stamp=.venv/.kuka-lab-installed spec="."
    if [ -n "$extra" ]; then
        spec=".[${extra}]"
        stamp="${base}-${extra}"
    fi
    _kuka_fresh "$stamp" && return 0
    if [ -n "$extra" ] && _kuka_fresh "$base"; then
        # kuka-lab and its compiled engine are installed and current: add the extra's
        # packages only, rather than reinstalling (and recompiling) kuka-lab itself.
        echo "kuka-lab: adding the '${extra}' packages to .venv" >&2
        .venv/bin/python - "$extra" <<'PY' || .venv/bin/python -m pip install --quiet --disable-pip-version-check -e "$spec"
import subprocess, sys, tomllib
with open("pyproject.toml", "rb") as f:
    reqs = tomllib.load(f)["project"]["optional-dependencies"][sys.argv[1]]
subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", *reqs], check=True)
PY
    else
        echo "kuka-lab: installing into .venv (pip install -e $spec; the first time takes a few minutes: it compiles the native engine)" >&2
        .venv/bin/python -m pip install --quiet --disable-pip-version-check -e "$spec"
        touch "$base"  # an install with an extra is also the plain install
    fi
    touch "$stamp"
}
