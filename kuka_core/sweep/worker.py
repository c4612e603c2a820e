"""One run of a sweep, where it runs (a pool process, a Ray worker, or this process): the
existing Runner on the job's Scenario, then its row and its session file.

A worker process keeps what it loaded between runs: the robots (`robots.robot`, each URDF
parsed once; a Runner clones its plant from it), the compiled engine's module and everything
the imports bring. What travels is small: the scenario as JSON in, the row and session.json
bytes out; the worker never writes into the results folder, so a Ray worker on another
machine needs no shared disk.
"""

from __future__ import annotations

import os
import signal
import time
from typing import Any

import msgspec

from .. import strict_json
from ..allocator import reuse_large_blocks
from ..controllers import GainError
from ..runner import Runner
from ..scenario import Scenario
from ..session import scenario_label, session_bytes
from .robots import robot

Payload = tuple[int, str, bytes, bytes]  # (index, run_id, scenario JSON, varied values JSON)


def init_worker(robots: list[str]) -> None:
    """A pool process's start: Ctrl-C is the parent's to handle (it stops the sweep and
    terminates the workers; a worker that took the signal itself would die mid-run and break
    the pool), the study's robots are loaded now rather than inside the first runs, and
    malloc keeps freed large blocks for the next run (`allocator.reuse_large_blocks`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    tune_allocator()
    for name in robots:
        robot(name)


_TUNED: list[bool] = []  # (set once per process)


def tune_allocator() -> None:
    """`allocator.reuse_large_blocks` once in this worker process: run after run allocates the
    same large arrays, which then reuse touched pages instead of faulting fresh ones in."""
    if not _TUNED:
        _TUNED.append(reuse_large_blocks())


def run_in_worker(payload: Payload, max_log_bytes: int | None = None) -> dict[str, Any]:
    """`run_payload` in a worker process that has no start hook (a Ray worker): the
    allocator tuned on its first run."""
    tune_allocator()
    return run_payload(payload, max_log_bytes)


def run_payloads(payloads: list[Payload], max_log_bytes: int | None = None) -> list[dict[str, Any]]:
    """`run_payload` of each, one after another: a pool task of several short runs (one
    wake-up of the sweep's process per task rather than per run; `backends.LocalPool`)."""
    return [run_payload(p, max_log_bytes) for p in payloads]


def run_payload(payload: Payload, max_log_bytes: int | None = None) -> dict[str, Any]:
    """Run one job; returns {"row": …, "session": bytes | None}. A scenario the Runner refuses
    (a user's file that fails to load, a gain length this arm does not take) gives a row with
    its sentence in "error" rather than an exception: it is a result of the study too."""
    index, rid, scenario_json, varied_json = payload
    t0 = time.perf_counter()
    scenario = msgspec.json.decode(scenario_json, type=Scenario)
    varied = msgspec.json.decode(varied_json)
    base = {"index": index, "run_id": rid, **varied}
    try:
        runner = Runner(scenario, robot=robot(scenario.robot), max_log_bytes=max_log_bytes)
    except (ValueError, GainError) as exc:
        return {"row": {**base, "error": str(exc), "wall_s": time.perf_counter() - t0, "worker_pid": os.getpid()},
                "session": None}
    t_setup = time.perf_counter()
    result = runner.run()
    obj = strict_json.strict({"label": scenario_label(result.scenario), **result.to_json()})
    session = session_bytes(runner)
    row = {**base, **flatten(obj, varied), "setup_s": t_setup - t0}
    row["wall_s"] = time.perf_counter() - t0
    row["worker_pid"] = os.getpid()
    return {"row": row, "session": session}


def flatten(obj: dict[str, Any], varied: dict[str, Any]) -> dict[str, Any]:
    """A run object (`run --json`) as one flat row: metrics as columns, the error at goal k as
    `error_at_goal_k_m` (1-based, as the goals are numbered), `max_goal_error_m` their
    maximum (null if the run stopped before a goal was due), warnings joined by "; ".
    A varied value keeps its own column (a user's file as given, not its label)."""
    metrics = dict(obj["metrics"])
    at_goal = metrics.pop("error_at_goal_m")
    row: dict[str, Any] = {k: obj[k] for k in ("label", "controller", "robot", "dt", "engine") if k not in varied}
    model = obj.get("model", {})
    for name in ("rotor_inertia", "controller_model"):
        if name not in varied:
            row[name] = model.get(name)
    for k, err in enumerate(at_goal, start=1):
        row[f"error_at_goal_{k}_m"] = err
    row["max_goal_error_m"] = None if (not at_goal or None in at_goal) else max(at_goal)
    row.update({k: v for k, v in metrics.items() if not k.endswith(strict_json.REASON_SUFFIX)})
    row.update({"diverged": obj["diverged"], "diverged_at_s": obj["diverged_at_s"],
                "diverged_reason": obj["diverged_reason"], "stopped_by": obj["stopped_by"],
                "warnings": "; ".join(obj["warnings"]), "error": None, "sim_wall_s": obj["sim_wall_s"]})
    return row


__all__ = ["Payload", "flatten", "init_worker", "run_in_worker", "run_payload", "run_payloads", "tune_allocator"]
