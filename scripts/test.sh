#!/usr/bin/env bash
# Run the test suite: ./scripts/test.sh [pytest args…]
# Sets itself up on first use (idempotent, quick once done):
#   .venv (python3.11, else python3) with `pip install -e ".[test]"`, redone when pyproject.toml changes;
#   Debian's chromium for the browser tests, via apt-get when /usr/bin/chromium is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

. scripts/_setup.sh
kuka_setup_venv test

if [ ! -x /usr/bin/chromium ] && command -v apt-get >/dev/null 2>&1; then
    if [ "$(id -u)" -eq 0 ]; then
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium </dev/null
    else
        echo "scripts/test.sh: /usr/bin/chromium is missing; run 'apt-get install chromium' as root for the browser tests" >&2
    fi
fi

exec .venv/bin/python -m pytest -q "$@"
