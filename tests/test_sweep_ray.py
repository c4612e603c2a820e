"""`kuka-lab sweep --backend ray` on a local Ray started by the sweep (`ray.init(num_cpus=2)`):
the same rows as the local pool, bit for bit (timing columns aside). Skipped where ray is not
installed (it is the optional extra `kuka-lab[cluster]`)."""

from __future__ import annotations

import pytest

import kuka_core

ray = pytest.importorskip("ray")

TASK = {"robot": "iiwa14-course", "controller": "pd", "dt": 1e-3, "segment_time": 0.3, "hold_time": 0.2}
TIMING = {"setup_s", "sim_wall_s", "wall_s", "worker_pid"}


@pytest.mark.slow
def test_ray_gives_the_local_backend_s_rows_bit_for_bit(tmp_path):
    spec = {**TASK, "grid": {"P": [50, 200], "D[6]": [0.5, 4.0]}}
    local = kuka_core.sweep(**spec, out=tmp_path / "local", workers=2)
    on_ray = kuka_core.sweep(**spec, out=tmp_path / "ray", backend="ray", workers=2)
    assert not ray.is_initialized()  # the sweep shut down the Ray it started
    keep = [c for c in local.column_names if c not in TIMING]
    assert on_ray.column_names == local.column_names
    assert on_ray.select(keep).to_pylist() == local.select(keep).to_pylist()
    assert (tmp_path / "ray" / "runs").is_dir() and on_ray.num_rows == 4
