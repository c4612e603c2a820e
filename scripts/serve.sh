#!/usr/bin/env bash
# Start the dashboard: ./scripts/serve.sh [kuka-lab serve options…]  (default http://127.0.0.1:8080)
# Sets up .venv on first use (pip install -e .), then runs `kuka-lab serve`.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/_setup.sh
kuka_setup_venv ""
exec .venv/bin/kuka-lab serve "$@"
