"""Benchmark the dynamics loop: whole-process cost vs a bare loop, real-time factors, log memory.

(a) Whole process, as a user runs it: `kuka-lab run --controller pd --robot iiwa14-course
    --dt 0.001 --hold-time 50 --json` (2 × 5 s segments + 50 s hold = 60 000 ticks, logging
    on; the default engine, native when built) against a bare Python loop in its own process
    (import pinocchio, load the same URDF, 60 000 × [g = computeGeneralizedGravity;
    τ = P(qd − q) + D(0 − q̇) + g; q̈ = aba; semi-implicit Euler], no logging), and the same
    `kuka-lab run` with `--engine python`. Interleaved, repeated; medians and their ratio.
    Issue target: ratio ≤ 1.3.
(b) Real-time factor (sim time / wall time of `Runner.run()`) of each controller with its
    defaults (gains and auto control period) on iiwa14, on both engines. Issue target: ≥ 50×.
(c) Memory of a 60 s log at 1 kHz: `Log.nbytes` and the process RSS growth, for 30/60/120 s
    runs (each in a fresh process) to show it is proportional.
(mujoco) The compiled tick against MuJoCo's (issue 20, item 6; target ratio ≤ 0.5), side by side
    in this process, interleaved: `Runner(Scenario(controller="pd", robot="iiwa14", dt=0.001,
    hold_time=…)).run()` (built-in pd on the native engine, logging every row; its loop wall
    time per tick, margin updates and block overhead included) against `mujoco.rollout` of the
    same arm: the bundled iiwa14 URDF loaded by MuJoCo, armature = the rotor inertia, gravcomp = 1
    on every body, contacts and constraints (joint limits) disabled, Euler at 1 ms, per joint a
    position actuator (kp = P) and a velocity actuator (kv = D) with pd's gains, the controls
    = the kuka run's logged plan rows (q_des, q̇_des), one thread, the state of every step
    returned (its log). Both trajectories are printed against each other (the same physics).
    Also the engine alone: the same ticks as one `NativeEngine.run` block (no margin updates).
    A first run (not timed) makes the motion's tables, which the timed runs share as the runs
    of a sweep do: the plan's rows and the desired ee points they imply.

The machine may be shared: the load average is printed with every section.

    python bench/bench_sim.py [--repeats 3] [--sections whole,rtf,memory,mujoco] [--profile] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
URDF = ROOT / "kuka_core" / "models" / "iiwa14-course.urdf"
STEPS = 60_000
CONTROLLERS = ["rrc", "impedance", "osc", "computed_torque", "pd"]

KUKA_RUN = ["run", "--controller", "pd", "--robot", "iiwa14-course", "--dt", "0.001", "--hold-time", "50", "--json"]

BARE_LOOP = f"""
import time
import numpy as np, pinocchio as pin
model = pin.buildModelFromUrdf({str(URDF)!r})
data = model.createData()
q = np.zeros(7); dq = np.zeros(7)
qd = np.array([1.0, 1.0, -1.0, -1.0, 1.0, 1.0, 1.0]); dqd = np.zeros(7)
P, D, dt = 100.0, 2.0, 1e-3
t0 = time.perf_counter()
for _ in range({STEPS}):
    g = pin.computeGeneralizedGravity(model, data, q)
    tau = P * (qd - q) + D * (dqd - dq) + g
    ddq = pin.aba(model, data, q, dq, tau)
    dq = dq + dt * ddq
    q = q + dt * dq
print(time.perf_counter() - t0)
"""

# Used only while `kuka-lab run` does not exist: the same scenario through the library.
RUNNER_FALLBACK = """
import json
from kuka_core import Runner, Scenario
res = Runner(Scenario(controller="pd", robot="iiwa14-course", dt=0.001, hold_time=50.0)).run()
print(json.dumps(res.to_json()))
"""

MEMORY_PROBE = """
import json, sys
import psutil
from kuka_core import Runner, Scenario
proc = psutil.Process()
rss0 = proc.memory_info().rss
res = Runner(Scenario(controller="pd", robot="iiwa14-course", dt=0.001, hold_time=float(sys.argv[1]) - 10.0)).run()
rss1 = proc.memory_info().rss
print(json.dumps({"seconds": float(sys.argv[1]), "ticks": len(res.log), "log_bytes": res.log.nbytes,
                  "rss_delta_bytes": rss1 - rss0, "rss_bytes": rss1}))
"""


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def cli_has_run() -> bool:
    probe = subprocess.run([sys.executable, "-m", "kuka_core.cli", "run", "--help"], cwd=ROOT,
                           capture_output=True, text=True, check=False)  # the exit code is the answer
    return probe.returncode == 0


def timed(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)  # exit codes checked below
    wall = time.perf_counter() - t0
    if out.returncode not in (0, 1):  # kuka-lab run exits 1 for a diverged run; that is still a timing
        raise RuntimeError(f"{' '.join(cmd[:4])} … failed ({out.returncode}): {out.stderr.strip()[-400:]}")
    return wall, out.stdout


def bench_whole(repeats: int) -> dict:
    """(a): interleaved whole-process timings, medians, ratio."""
    use_cli = cli_has_run()
    kuka_cmd = [sys.executable, "-m", "kuka_core.cli", *KUKA_RUN] if use_cli else [sys.executable, "-c", RUNNER_FALLBACK]
    bare_cmd = [sys.executable, "-c", BARE_LOOP]
    load_before = load()
    python_cmd = [*kuka_cmd, "--engine", "python"] if use_cli else None
    kuka, bare, kuka_loop, bare_loop, py, py_loop, engine = [], [], [], [], [], [], "python"
    timed(bare_cmd)  # warm the file cache for both (imports, URDF)
    timed(kuka_cmd)
    for _ in range(repeats):
        wall, out = timed(kuka_cmd)
        kuka.append(wall)
        kuka_loop.append(float(json.loads(out)["sim_wall_s"]))
        engine = json.loads(out).get("engine", "python")
        wall, out = timed(bare_cmd)
        bare.append(wall)
        bare_loop.append(float(out.strip().splitlines()[-1]))
        if python_cmd is not None:
            wall, out = timed(python_cmd)
            py.append(wall)
            py_loop.append(float(json.loads(out)["sim_wall_s"]))
    result = {
        "kuka_command": " ".join(["kuka-lab", *KUKA_RUN]) if use_cli else "python -c Runner(Scenario(pd, iiwa14-course, dt=1e-3, hold 50 s)).run()",
        "steps": STEPS, "repeats": repeats, "engine": engine,
        "python_engine_process_s": py, "python_engine_median_s": statistics.median(py) if py else None,
        "python_engine_loop_median_s": statistics.median(py_loop) if py_loop else None,
        "kuka_process_s": kuka, "bare_process_s": bare,
        "kuka_median_s": statistics.median(kuka), "bare_median_s": statistics.median(bare),
        "kuka_loop_median_s": statistics.median(kuka_loop), "bare_loop_median_s": statistics.median(bare_loop),
        "load_before": load_before, "load_after": load(),
    }
    result["ratio"] = result["kuka_median_s"] / result["bare_median_s"]
    result["loop_ratio"] = result["kuka_loop_median_s"] / result["bare_loop_median_s"]
    result["kuka_us_per_tick"] = result["kuka_loop_median_s"] / STEPS * 1e6
    result["bare_us_per_step"] = result["bare_loop_median_s"] / STEPS * 1e6
    return result


def bench_rtf(repeats: int) -> dict:
    """(b): sim time / wall time of Runner.run() per controller and engine (defaults, iiwa14);
    best of repeats."""
    from kuka_core import Runner, Scenario, native

    load_before = load()
    engines = ["native", "python"] if native.available() else ["python"]
    rows = []
    for name, engine in [(c, e) for c in CONTROLLERS for e in engines]:
        walls = []
        for _ in range(repeats):
            runner = Runner(Scenario(controller=name, engine=engine))
            result = runner.run()
            walls.append(result.wall_s)
        sim_s = runner.n_steps * runner.dt
        wall = min(walls)  # the least disturbed run on a shared machine
        rows.append({"controller": name, "engine": engine, "dt_s": runner.dt, "sim_s": sim_s, "wall_s": wall,
                     "rtf": sim_s / wall, "us_per_tick": wall / runner.n_steps * 1e6,
                     "diverged": result.diverged})
    return {"rows": rows, "load_before": load_before, "load_after": load()}


def bench_memory() -> dict:
    """(c): Log.nbytes and RSS growth for 30/60/120 s runs, each in a fresh process."""
    load_before = load()
    rows = []
    for seconds in (30, 60, 120):
        _, out = timed([sys.executable, "-c", MEMORY_PROBE, str(seconds)])
        rows.append(json.loads(out))
    for prev, row in zip([None, *rows], rows, strict=False):  # each row with the one before it (None first)
        row["log_bytes_per_tick"] = row["log_bytes"] / row["ticks"]
        row["rss_delta_bytes_per_tick"] = row["rss_delta_bytes"] / row["ticks"]
        if prev is not None:  # proportionality: what each extra tick costs, fixed overhead removed
            row["rss_marginal_bytes_per_tick"] = ((row["rss_delta_bytes"] - prev["rss_delta_bytes"])
                                                  / (row["ticks"] - prev["ticks"]))
    return {"rows": rows, "load_before": load_before, "load_after": load()}


MUJOCO_COMPILER = '<mujoco><compiler discardvisual="true" balanceinertia="false" fusestatic="false"/></mujoco>'
MUJOCO_HOLD_S = 10.0  # the pd run: 2 × 5 s segments + this hold = 20 000 ticks at 1 ms


def mujoco_pd_model(P: np.ndarray, D: np.ndarray, armature: np.ndarray, dt: float) -> Any:
    """MuJoCo's model of the issue's reference: the bundled iiwa14 URDF, `armature` [kg·m²]
    on every dof, gravcomp on every body, contacts and constraints (limits) off, no damping
    or friction loss, Euler at `dt` [s], per joint a position actuator (kp = P [N·m/rad]) and
    a velocity actuator (kv = D [N·m·s/rad]); controls: q_des (7) then q̇_des (7)."""
    import mujoco

    from kuka_core.robot import MODELS_DIR, ROBOTS

    text = (MODELS_DIR / ROBOTS["iiwa14"].urdf).read_text()
    head = text.index(">", text.index("<robot")) + 1
    spec = mujoco.MjSpec.from_string(text[:head] + MUJOCO_COMPILER + text[head:])
    spec.option.timestep = dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT | mujoco.mjtDisableBit.mjDSBL_CONTACT
    for body in spec.bodies:
        body.gravcomp = 1.0
    joints = list(spec.joints)
    for j, joint in enumerate(joints):
        spec.add_actuator(name=f"kp{j}", target=joint.name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_position(kp=float(P[j]))
    for j, joint in enumerate(joints):
        spec.add_actuator(name=f"kv{j}", target=joint.name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_velocity(kv=float(D[j]))
    model = spec.compile()
    model.dof_damping[:] = 0.0  # (the URDF's <dynamics damping>: kuka-lab applies it only when asked)
    model.dof_frictionloss[:] = 0.0
    model.dof_armature[:] = armature
    return model


def bench_mujoco(repeats: int) -> dict:
    """(mujoco): µs per tick of the compiled pd tick with logging (Runner.run, and the engine
    alone) against mujoco.rollout's µs per step on the same arm; interleaved, medians."""
    import mujoco
    from mujoco import rollout

    from kuka_core import Runner, Scenario
    from kuka_core.engines import NativeEngine

    load_before = load()
    scenario = Scenario(controller="pd", robot="iiwa14", dt=0.001, hold_time=MUJOCO_HOLD_S, engine="native")
    first = Runner(scenario)
    res = first.run()
    ticks = len(res.log)
    pd = first.controller  # (the built-in PD: its per-joint gains, as the compiled law reads them)
    P, D = np.array(getattr(pd, "P"), dtype=np.float64), np.array(getattr(pd, "D"), dtype=np.float64)  # noqa: B009
    model = mujoco_pd_model(P, D, first.robot.armature, 0.001)
    data = mujoco.MjData(model)
    spec_full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.empty(mujoco.mj_stateSize(model, spec_full))
    mujoco.mj_getState(model, data, state0, spec_full)
    control = np.concatenate([res.log.column("q_des"), res.log.column("dq_des")], axis=1)[None]
    kuka_us, engine_us, mj_us = [], [], []
    states = None
    for _ in range(repeats):
        runner = Runner(scenario)
        kuka_us.append(runner.run().wall_s / ticks * 1e6)
        # The engine alone: the same ticks in one block (no margin updates, no Python between blocks).
        runner = Runner(scenario)
        backend = runner.backend
        assert isinstance(backend, NativeEngine)
        t0 = time.perf_counter()
        backend.run(ticks, runner.controller, None, 0.0, 1 << 30)
        engine_us.append((time.perf_counter() - t0) / ticks * 1e6)
        t0 = time.perf_counter()  # (rollout allocates its state output, as the Runner its log)
        states, _ = rollout.rollout(model, data, state0[None], control, nstep=ticks)
        mj_us.append((time.perf_counter() - t0) / ticks * 1e6)
    assert states is not None
    q_mj = states[0, :, 1:1 + model.nq]  # (FULLPHYSICS: time, qpos, qvel, …) after each step
    q_kuka = res.log.column("q")
    result = {"ticks": ticks, "repeats": repeats, "P": P.tolist(), "D": D.tolist(),
              "kuka_us_per_tick": kuka_us, "engine_us_per_tick": engine_us, "mujoco_us_per_step": mj_us,
              "kuka_median_us": statistics.median(kuka_us), "engine_median_us": statistics.median(engine_us),
              "mujoco_median_us": statistics.median(mj_us),
              "max_abs_q_difference_rad": float(np.abs(q_mj[:-1] - q_kuka[1:]).max()),
              "mujoco_version": mujoco.__version__, "load_before": load_before, "load_after": load()}
    result["ratio"] = result["kuka_median_us"] / result["mujoco_median_us"]
    result["engine_ratio"] = result["engine_median_us"] / result["mujoco_median_us"]
    return result


def profile_tick(top: int = 18) -> str:
    """cProfile of the 60 s PD run's tick path (in this process), sorted by own time."""
    import cProfile
    import io
    import pstats

    from kuka_core import Runner, Scenario

    runner = Runner(Scenario(controller="pd", robot="iiwa14-course", dt=0.001, hold_time=50.0))
    prof = cProfile.Profile()
    prof.enable()
    runner.run()
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    return buf.getvalue()


def print_report(report: dict) -> None:
    if "whole" in report:
        w = report["whole"]
        print(f"(a) whole process, {w['steps']} ticks, {w['repeats']} interleaved repeats; "
              f"load {w['load_before']} → {w['load_after']}")
        print(f"    kuka:  {w['kuka_command']}")
        print("    bare:  python -c <pinocchio loop: gravity + PD + aba + semi-implicit Euler>")
        print(f"    {'':14}{'median s':>10}{'loop s':>9}{'µs/step':>9}   each run s")
        for label, key, per in (("kuka-lab run", "kuka", "kuka_us_per_tick"), ("bare loop", "bare", "bare_us_per_step")):
            print(f"    {label:14}{w[key + '_median_s']:10.3f}{w[key + '_loop_median_s']:9.3f}{w[per]:9.1f}   "
                  f"{' '.join(f'{v:.2f}' for v in w[key + '_process_s'])}")
        if w["python_engine_median_s"] is not None:
            print(f"    {'--engine python':14}{w['python_engine_median_s']:10.3f}{w['python_engine_loop_median_s']:9.3f}"
                  f"{w['python_engine_loop_median_s'] / w['steps'] * 1e6:9.1f}   "
                  f"{' '.join(f'{v:.2f}' for v in w['python_engine_process_s'])}")
        print(f"    ratio kuka-lab run ({w['engine']} engine) / bare loop, whole process: {w['ratio']:.2f}  "
              f"(target ≤ 1.3);  loop only {w['loop_ratio']:.2f}")
    if "rtf" in report:
        r = report["rtf"]
        print(f"(b) real-time factor, defaults on iiwa14; load {r['load_before']} → {r['load_after']}")
        print(f"    {'controller':18}{'engine':>8}{'dt ms':>8}{'sim s':>8}{'wall s':>9}{'µs/tick':>9}{'RTF':>8}")
        for row in r["rows"]:
            flag = "  DIVERGED" if row["diverged"] else ""
            print(f"    {row['controller']:18}{row['engine']:>8}{row['dt_s'] * 1e3:8.3g}{row['sim_s']:8.1f}{row['wall_s']:9.3f}"
                  f"{row['us_per_tick']:9.1f}{row['rtf']:8.1f}{flag}")
        print("    (target ≥ 50×)")
    if "memory" in report:
        m = report["memory"]
        print(f"(c) log memory, pd on iiwa14-course at 1 kHz; load {m['load_before']} → {m['load_after']}")
        print(f"    {'sim s':>6}{'ticks':>9}{'Log.nbytes MB':>15}{'B/tick':>8}{'RSS Δ MB':>10}{'B/tick':>8}")
        for row in m["rows"]:
            print(f"    {row['seconds']:6.0f}{row['ticks']:9d}{row['log_bytes'] / 1e6:15.2f}{row['log_bytes_per_tick']:8.0f}"
                  f"{row['rss_delta_bytes'] / 1e6:10.2f}{row['rss_delta_bytes_per_tick']:8.0f}")
        steps = [f"{a['seconds']:.0f}→{b['seconds']:.0f} s: {b['rss_marginal_bytes_per_tick']:.0f}" for a, b in pairwise(m["rows"])]
        print(f"    RSS growth per extra tick (B): {', '.join(steps)}  (log 386 + tabulated reference 168)")
    if "mujoco" in report:
        m = report["mujoco"]
        print(f"(mujoco) pd on iiwa14 at 1 ms, {m['ticks']} ticks, {m['repeats']} interleaved repeats, "
              f"mujoco {m['mujoco_version']}; load {m['load_before']} → {m['load_after']}")
        for label, key in (("kuka-lab Runner.run (logged)", "kuka"), ("kuka-lab engine alone", "engine"),
                           ("mujoco.rollout", "mujoco")):
            runs = m[f"{key}_us_per_tick" if key != "mujoco" else "mujoco_us_per_step"]
            print(f"    {label:30}{m[key + '_median_us']:7.2f} µs/tick   runs: {' '.join(f'{v:.2f}' for v in runs)}")
        print(f"    ratio kuka-lab / mujoco: {m['ratio']:.2f} (target ≤ 0.5); engine alone {m['engine_ratio']:.2f}; "
              f"max |q_mujoco − q_kuka| {m['max_abs_q_difference_rad']:.1e} rad (same physics)")
    if "profile" in report:
        print("(profile) pd, iiwa14-course, 60 s at 1 kHz, by own time:")
        print(report["profile"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats for (a), best-of for (b)")
    parser.add_argument("--sections", default="whole,rtf,memory,mujoco",
                        help="comma list of: whole, rtf, memory, mujoco")
    parser.add_argument("--profile", action="store_true", help="also cProfile the PD tick path")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args(argv)
    sections = {s.strip() for s in args.sections.split(",") if s.strip()}
    unknown = sections - {"whole", "rtf", "memory", "mujoco"}
    if unknown or args.repeats < 1:
        parser.error(f"unknown section(s) {sorted(unknown)}" if unknown else "--repeats must be ≥ 1")
    report: dict = {"python": sys.version.split()[0], "cpus": os.cpu_count(), "load_start": load()}
    if "whole" in sections:
        report["whole"] = bench_whole(args.repeats)
    if "rtf" in sections:
        report["rtf"] = bench_rtf(args.repeats)
    if "memory" in sections:
        report["memory"] = bench_memory()
    if "mujoco" in sections:
        report["mujoco"] = bench_mujoco(args.repeats)
    if args.profile:
        report["profile"] = profile_tick()
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"python {report['python']}, {report['cpus']} CPUs, load average {report['load_start']}")
        print_report(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
