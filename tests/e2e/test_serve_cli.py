"""`kuka-lab serve` as a user starts it: the URL line, a clean stop, a taken port."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

from conftest import free_port  # tests/e2e/conftest.py (rootdir-relative import)

REPO = Path(__file__).resolve().parents[2]


def serve(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kuka_core.cli", "serve", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout, check=False)


def test_serve_prints_the_url_and_stops_cleanly():
    port = free_port()
    done = serve("--port", str(port), "--run-seconds", "1.5")
    assert done.returncode == 0, done.stderr
    assert f"http://127.0.0.1:{port}" in done.stdout
    assert "warning" not in done.stderr.lower()  # loopback: no exposure warning


def test_serve_on_a_taken_port_exits_2_with_a_sentence():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = serve("--port", str(port), "--run-seconds", "1")
    assert done.returncode == 2
    assert f"port {port}" in done.stderr and "--port" in done.stderr
    assert "Traceback" not in done.stderr
    assert done.stdout == ""
