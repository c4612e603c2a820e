#!/usr/bin/env bash
# Build kuka-lab's sdist and wheel (python -m build) and smoke-test the wheel in a fresh venv:
# `kuka-lab --version`, `kuka-lab fk` at home, and `kuka-lab serve` answering HTTP 200 with
# its logo and static files inside the installed package. Called by .ci/run after the tests.
#   ./scripts/check_wheel.sh            (uses .venv's python to build; needs the network for
#                                        the build and run dependencies, as pip install does)
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'kill "${server_pid:-0}" 2>/dev/null || true; rm -rf "$work"' EXIT

py=.venv/bin/python
"$py" -m pip install --quiet --disable-pip-version-check build
echo "check_wheel: building sdist and wheel (compiles the native engine)" >&2
"$py" -m build --outdir "$work/dist" . >"$work/build.log" 2>&1 || { tail -30 "$work/build.log"; exit 1; }
ls "$work/dist"
wheel=$(ls "$work"/dist/*.whl)
sdist=$(ls "$work"/dist/*.tar.gz)

# The sdist carries the native engine's headers (the wheel is built from it, and without them
# the optional extension would be skipped silently), and the wheel holds the compiled engine.
"$py" - "$sdist" "$wheel" <<'PY'
import os, sys, tarfile, zipfile
from pathlib import Path
names = {n.split("/", 1)[1] for n in tarfile.open(sys.argv[1]).getnames() if "/" in n}
headers = sorted(str(p) for p in Path("kuka_core/native").rglob("*.hpp"))
missing = [h for h in ["kuka_core/native/engine.cpp", *headers] if h not in names]
assert headers and not missing, f"the sdist lacks {missing}"
engine = [n for n in zipfile.ZipFile(sys.argv[2]).namelist() if n.startswith("kuka_core/native/_engine")]
assert engine or os.environ.get("KUKA_LAB_NO_NATIVE"), "the wheel has no compiled engine (see the build log)"
print(f"check_wheel: sdist holds engine.cpp and {len(headers)} headers; wheel engine: {engine or 'none'}")
PY

# What the wheel holds: our three packages (the library, the notebook layer, the dashboard),
# the URDFs, the static files; no top-level `app`.
"$py" - "$wheel" <<'PY'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
tops = sorted({n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))})
assert tops == ["kuka_core", "kuka_lab", "kuka_lab_app"], tops
for need in ("kuka_core/models/iiwa14.urdf", "kuka_core/models/course-iiwa.urdf", "kuka_core/models/course-iiwa.LICENSE",
             "kuka_core/py.typed", "kuka_lab/course.py", "kuka_lab_app/replay/clock.py", "kuka_lab_app/static/logo.svg",
             "kuka_lab_app/static/kuka-lab.css", "kuka_lab_app/static/panel-hooks.js"):
    assert need in names, f"{need} missing from the wheel"
print(f"check_wheel: wheel holds {', '.join(tops)} and the static files")
PY

python=$(command -v python3.11 || command -v python3)
"$python" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install --quiet --disable-pip-version-check "$wheel"
cd "$work"  # away from the checkout, so nothing imports from the source tree
"$work/venv/bin/kuka-lab" --version
"$work/venv/bin/kuka-lab" fk 0 0 0 0 0 0 0 --json | "$work/venv/bin/python" -c \
    "import json, sys; p = json.load(sys.stdin)['position']; assert abs(p[2] - 1.301) < 1e-12, p; print('check_wheel: fk ok', p)"
"$work/venv/bin/kuka-lab" sweep --workers 0 --robot iiwa14-course --dt 0.001 --segment-time 0.3 --hold-time 0.2 \
    --grid P=50,100 --out "$work/sweep" --json | "$work/venv/bin/python" -c \
    "import json, sys; o = json.load(sys.stdin); assert o['recorded'] == 2, o; print('check_wheel: sweep ok (kuka_core.sweep, pyarrow)')"
"$work/venv/bin/python" -c "from kuka_lab_app.theme import logo_svg, static_dir; assert logo_svg(), static_dir(); print('check_wheel: logo at', static_dir())"
"$work/venv/bin/python" -c "import kuka_lab.course, kuka_lab.lab, kuka_lab_app.replay.replay; print('check_wheel: kuka_lab.course, Lab and the replay import')"

port=$("$work/venv/bin/python" -c "import socket; s = socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])")
"$work/venv/bin/kuka-lab" serve --port "$port" --robot iiwa14-course --run-seconds 60 >"$work/serve.log" 2>&1 &
server_pid=$!
for _ in $(seq 120); do
    if "$work/venv/bin/python" -c "import urllib.request, sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:$port/', timeout=2).status == 200 else 1)" 2>/dev/null; then
        echo "check_wheel: serve answers HTTP 200 on 127.0.0.1:$port"
        exit 0
    fi
    sleep 0.5
done
cat "$work/serve.log"
echo "check_wheel: the installed dashboard did not answer within 60 s" >&2
exit 1
