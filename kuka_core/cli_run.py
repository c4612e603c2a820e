"""`kuka-lab run` and `kuka-lab compare`: headless experiments from the command line.

Registered into `cli._EXTRA_COMMANDS`. Everything that can be checked is checked before
simulating (the scenario, the log's memory budget, the --out folder and its file names),
so a refusal (exit 2) costs nothing; once a run has started nothing it computed is lost: a
diverged run exits 3 with its JSON and partial log, a failed --out write still prints the
results (with "export_error"), Ctrl-C keeps the partial log when --out was given.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import msgspec

from . import native, progress, strict_json
from .budget import DEFAULT_MAX_LOG_BYTES, LogBudgetError, check_log_budget
from .cli import EXIT_CODES, EXIT_FAILED, Interrupted, UsageError, _robot, emit, emit_json, note
from .controllers import CONTROLLERS
from .runner import Runner, RunResult, _event_dts
from .scenario import Scenario
from .export import (
    RUN_FILES,
    ExportError,
    check_out_dir,
    export_bundle,
    run_object,
    write_files,
)
from .report import compare_report, metric_rows, summary_cells, summary_columns
from .session import SessionError, check_scenario, read_session, scenario_label
from .sim import INTEGRATORS
from .user_controller import UserCode, UserCodeError

EXIT_OK, EXIT_USAGE, EXIT_DIVERGED = 0, 2, 3
AUTO_DT_MAX = 1e-3  # the longest control period the automatic choice takes [s]
MAX_GOAL_M = 1e3  # --goal coordinates beyond this are typos, not experiments (the arms reach ~1.3 m) [m]
MIN_SEGMENT_S = 1e-6  # shorter min-jerk segments overflow (1/T⁵ for T ≲ 1e-62) and mean a jump anyway [s]
MAX_SUBSTEPS = 10_000  # --substeps above this would run for hours (and overflow the native engine's int)
PROGRESS_EVERY_S = 0.5  # simulated time between progress updates [s]

# compare's rows: (controller, gains); labels come from session.scenario_label.
COMPARE_RUNS: list[tuple[str, dict[str, Any]]] = [
    ("pd", {}), ("rrc", {}), ("impedance", {}), ("impedance", {"joint_damping": False}),
    ("computed_torque", {}), ("osc", {})]

RUN_EPILOG = f"""--no-damping: "damping not allowed", the seed's second case: impedance drops its joint
damping term -D*dq (gains joint_damping=false); for every controller it also keeps the
model's viscous joint damping off (it is off by default; contradicts --joint-damping).
--session FILE (or a folder holding session.json) re-runs a saved run bit for bit; flags
given with it override the session's values. With a different --controller or --robot
only what the session set itself carries over (not its gains if the controller changes);
default gains and the control period are then those of the new choice.

{EXIT_CODES}"""

COMPARE_EPILOG = f"""Rows: pd, rrc, impedance, impedance_no_damping (impedance without its joint damping
term), computed_torque, osc, each with its default gains on the same task and its own
automatic control period unless --dt is given. --out DIR writes one folder per run (as
run --out) and compare.html, all or nothing.

{EXIT_CODES}"""


def register(sub: argparse._SubParsersAction) -> None:
    """Add `run` and `compare` to the kuka-lab parser."""
    run = sub.add_parser("run", help="simulate one controller on a task (the course's by default)",
                         description="Simulate one controller from home through the goals and print metrics.",
                         epilog=RUN_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("--controller", metavar="NAME|FILE.py[:fn]",
                     help=f"one of: {', '.join(CONTROLLERS)}, or your own controller file (function `controller`, "
                          f"or FILE.py:NAME); required unless --session")
    run.add_argument("--allow-code", action="store_true",
                     help="run a session that embeds a user's controller source (that is executing its code)")
    run.add_argument("--gains", metavar="JSON", help='gain overrides as a JSON object, e.g. \'{"P": 100, "D": [2, 2, 2, 2, 2, 2, 2]}\'')
    run.add_argument("--no-damping", action="store_true", help="no joint damping: impedance without -D*dq (see below)")
    run.add_argument("--no-gravity-comp", action="store_true", help="the simulator adds no g(q) (default: on for pd/rrc/computed_torque)")
    run.add_argument("--no-saturate", action="store_true", help="do not clip torques at the effort limits")
    run.add_argument("--joint-limits", choices=["clamp", "ignore"], help="at a joint limit: inelastic stop (default) or ignore")
    run.add_argument("--session", metavar="FILE", help="re-run a session.json (flags given too override it)")
    _add_task_args(run, "write session.json, log.csv, log.npz and report.html there")
    run.set_defaults(func=cmd_run)

    cmp = sub.add_parser("compare", help="run every controller on the same task and tabulate the metrics",
                         description="Run every controller on the same task and print one row per run.",
                         epilog=COMPARE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    cmp.add_argument("--controller", metavar="FILE.py[:fn]", action="append", default=[],
                     help="add your own controller file as a row (repeatable)")
    _add_task_args(cmp, "write a folder per run and compare.html there")
    cmp.set_defaults(func=cmd_compare)


def _add_task_args(p: argparse.ArgumentParser, out_help: str) -> None:
    from .robot import ROBOTS

    p.add_argument("--robot", choices=list(ROBOTS), help="robot model (default iiwa14)")
    p.add_argument("--goal", nargs=3, action="append", metavar=("X", "Y", "Z"), type=float,
                   help="an ee goal [m], repeat for several (default: the course's two goals)")
    p.add_argument("--segment-time", nargs="+", type=float, metavar="S",
                   help="seconds to reach each goal: one for all, or one per goal (default 5)")
    end = p.add_mutually_exclusive_group()
    end.add_argument("--hold-time", type=float, metavar="S", help="simulated after the last goal is due (default 2)")
    end.add_argument("--duration", type=float, metavar="S", help="total simulated time instead")
    p.add_argument("--dt", type=float, metavar="S", help="control period [s] (default: chosen per controller for stability)")
    p.add_argument("--integrator", choices=list(INTEGRATORS), help="default semi_implicit_euler (the course's)")
    p.add_argument("--substeps", type=int, metavar="N", help="physics steps per control tick (default 1)")
    p.add_argument("--joint-damping", action="store_true", help="model viscous joint damping on (0.5 N·m·s/rad on the iiwa)")
    rotor = p.add_mutually_exclusive_group()
    rotor.add_argument("--rotor-inertia", dest="rotor_inertia", action="store_const", const=True,
                       help="the motors' reflected rotor inertia in the plant (Drake's iiwa14 figures; default on "
                            "for iiwa14, off for iiwa14-course; other arms have no rotor data)")
    rotor.add_argument("--no-rotor-inertia", dest="rotor_inertia", action="store_const", const=False,
                       help="links only: no rotor inertia in the plant")
    p.add_argument("--controller-model", choices=["plant", "links_only", "course"],
                   help="the model the controller computes with (M, g): the plant as simulated (default), "
                        "the plant links only, or the course's iiwa14 inertias (a model-mismatch experiment)")
    p.add_argument("--engine", choices=["auto", "native", "python"],
                   help="control loop: compiled (native), Python, or auto (native when built; default)")
    p.add_argument("--out", metavar="DIR", help=out_help)
    p.add_argument("--json", action="store_true", help="print JSON (a run object; compare: a list)")
    p.add_argument("--max-log-gb", type=float, metavar="GB",
                   help=f"cap on the memory of a run's log [GB = 1e9 bytes] (default {DEFAULT_MAX_LOG_BYTES / 1e9:g}; "
                        "compare shares it among its runs); a longer run is refused before it starts")
    p.add_argument("--progress", action="store_true", help="show progress on stderr even when it is not a terminal "
                   "(on a terminal it appears after 2 s)")


class RunInterrupted(Exception):
    """Ctrl-C during a simulation; carries what was computed up to then."""

    def __init__(self, result: RunResult) -> None:
        super().__init__("interrupted")
        self.result = result


# -- run --------------------------------------------------------------------------------------
def cmd_run(args: argparse.Namespace) -> int:
    scenario = _run_scenario(args)
    cap = _max_log_bytes(args)
    _check_budget(scenario, cap)
    _check_out(args.out, RUN_FILES)
    try:
        result = _simulate(scenario, cap, args.progress)
    except RunInterrupted as stop:
        raise Interrupted(_keep_partial(stop.result, args.out)) from None
    obj = run_json(result)
    export_error = None
    if args.out:
        try:
            obj["files"] = [str(p) for p in write_files(export_bundle(result), args.out)]
        except ExportError as exc:
            obj["export_error"] = export_error = str(exc)
        except KeyboardInterrupt:
            raise Interrupted(f"while writing {args.out}, after the run had finished: nothing was written there "
                              "and the metrics were not printed") from None
    if args.json:
        emit_json(obj)
    else:
        _print_run({**run_object(result), "files": obj.get("files")}, result)
    if export_error:  # after the results: they are printed, only the files are missing
        print(f"kuka-lab: error: {export_error} (the results above were printed)", file=sys.stderr)
    if result.diverged:
        return EXIT_DIVERGED
    return EXIT_FAILED if export_error else EXIT_OK


def run_json(result: RunResult) -> dict[str, Any]:
    """The run object for --json: as `export.run_object`, but a non-finite number is null
    with a "<key>_reason" beside it (`strict_json`)."""
    return strict_json.strict({"label": scenario_label(result.scenario), **result.to_json()})


def _keep_partial(result: RunResult, out: str | None) -> str:
    """After Ctrl-C: write the partial run to `out` if given; the sentence says what was kept."""
    sim_t, total = result.runner.sim.t, result.scenario.total_time()
    where = f"stopped at t = {sim_t:.3f} s of {total:g} s"
    if not out:
        return f"{where}; nothing was written (with --out DIR the partial log is kept)"
    try:
        write_files(export_bundle(result), out)
    except ExportError as exc:
        return f"{where}; the partial log could not be written: {exc}"
    except KeyboardInterrupt:
        return f"{where}; interrupted again while writing {out}: nothing was written there"
    return (f"{where}; the partial log ({len(result.log)} ticks) was written to {out} "
            f"({', '.join(RUN_FILES)}; its session.json re-runs the whole run)")


def user_code_arg(value: str) -> UserCode | None:
    """A --controller value that names a file (`x.py`, `x.py:fn`), read now; None for a name."""
    if not (value.endswith(".py") or ".py:" in value):
        return None
    try:
        return UserCode.from_file(value)
    except UserCodeError as exc:
        raise UsageError(str(exc)) from None


def _allow_embedded_code(session_codes: list[UserCode], given: UserCode | None, allow: bool, where: str) -> None:
    """Refuse to execute a session's embedded source unless --allow-code, or the user named
    the same file (same SHA-256) with --controller."""
    for code in session_codes:
        if allow or (given is not None and given.sha256 == code.sha256):
            continue
        raise UsageError(f"{where} embeds the source of {code.label} (sha256 {code.sha256[:12]}…); running it executes "
                         f"that code: pass --allow-code if you trust it, or --controller with the same file")


def _run_scenario(args: argparse.Namespace) -> Scenario:
    """The scenario from --session (if any) with the explicit flags applied over it."""
    given = user_code_arg(args.controller) if args.controller else None
    if given is not None:
        args.controller = given.label
    if args.session:
        try:
            session = read_session(args.session)
        except SessionError as exc:
            raise UsageError(str(exc)) from None
        except RecursionError:  # msgspec's decoder stops at its depth limit this way
            raise UsageError(f"session file {args.session} is nested too deeply to be a session") from None
        for text in session.version_notes():
            note(f"{text}; the log may differ in the last bits")
        if session.resolved.engine == "native" and not native.available() and args.engine is None:
            print("kuka-lab: note: the session ran on the native engine, which is not built here; running it on "
                  "the Python engine (same physics, the log differs in the last bits)", file=sys.stderr)
            session.resolved.engine = "python"
        raw = session.scenario
        _allow_embedded_code(raw.user_code, given, args.allow_code, f"session {args.session}")
        new_controller = args.controller and args.controller != raw.controller
        if new_controller or (args.robot and args.robot != raw.robot):
            # Only what the session set itself carries over; defaults and dt are the new choice's.
            base = msgspec.structs.replace(raw, controller=args.controller or raw.controller,
                                           gains={} if new_controller else raw.gains)
        else:
            base = session.replay_scenario()
    elif args.controller:
        base = Scenario(controller=args.controller, user_code=[given] if given is not None else [])
    else:
        raise UsageError("give --controller NAME (one of: " + ", ".join(CONTROLLERS) + ") or --session FILE")
    changes = _task_changes(args)
    gains = dict(base.gains)
    if args.gains is not None:
        gains.update(_parse_gains(args.gains))
    if args.no_damping:
        if args.joint_damping:
            raise UsageError("--no-damping and --joint-damping contradict each other; give one")
        changes["joint_damping"] = False
        if (changes.get("controller") or base.controller) == "impedance":
            gains["joint_damping"] = False
    if args.no_gravity_comp:
        changes["gravity_comp"] = False
    if args.no_saturate:
        changes["saturate"] = False
    if args.joint_limits:
        changes["joint_limits"] = args.joint_limits
    return _checked(msgspec.structs.replace(base, gains=gains, **changes))


def _task_changes(args: argparse.Namespace) -> dict[str, Any]:
    """Scenario fields given explicitly by the task flags shared by run and compare."""
    changes: dict[str, Any] = {}
    if args.robot:
        changes["robot"] = args.robot
    if args.goal:
        for k, goal in enumerate(args.goal, start=1):
            far = [v for v in goal if not abs(v) <= MAX_GOAL_M]  # also catches NaN
            if far:
                raise UsageError(f"--goal {k}: {far[0]:g} m is not a position to send an arm to (each of x y z "
                                 f"must be finite, within ±{MAX_GOAL_M:g} m)")
        changes["goals"] = [list(g) for g in args.goal]
    if args.segment_time:
        short = [v for v in args.segment_time if not v >= MIN_SEGMENT_S]
        if short and all(math.isfinite(v) and v > 0 for v in short):  # ≤ 0 and NaN: the scenario's own sentence
            raise UsageError(f"--segment-time {short[0]:g} s is too short to plan (at least {MIN_SEGMENT_S:g} s: "
                             "min-jerk divides by its fifth power)")
        changes["segment_time"] = args.segment_time[0] if len(args.segment_time) == 1 else list(args.segment_time)
    if args.hold_time is not None:
        changes["hold_time"] = args.hold_time
    if args.duration is not None:
        changes["duration"] = args.duration
    if args.substeps is not None and args.substeps > MAX_SUBSTEPS:
        # Not a memory risk but a time one: every sub-step is an ABA call (and the native
        # engine takes a C int).
        raise UsageError(f"--substeps must be 1…{MAX_SUBSTEPS} physics steps per control tick, got {args.substeps}")
    for name in ("dt", "integrator", "substeps", "engine", "rotor_inertia", "controller_model"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.joint_damping:
        changes["joint_damping"] = True
    return changes


def _parse_gains(text: str) -> dict[str, Any]:
    try:
        gains = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UsageError(f"--gains is not valid JSON ({exc.msg} at character {exc.pos}): {_short(text)}") from None
    except RecursionError:
        raise UsageError("--gains is nested too deeply to be gains; give an object such as '{\"P\": 100}'") from None
    if not isinstance(gains, dict):
        raise UsageError(f'--gains must be a JSON object such as \'{{"P": 100}}\', got {_short(text)}')
    return gains


def _short(text: str, limit: int = 60) -> str:
    return repr(text if len(text) <= limit else text[:limit] + "…")


def _checked(scenario: Scenario) -> Scenario:
    try:
        check_scenario(scenario)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return scenario


CLI_HINT = "use a larger --dt or a shorter --segment-time / --hold-time / --duration, or raise --max-log-gb"
AUTO_DT_HINT = ("use a shorter --segment-time / --hold-time / --duration (the automatic control period is 1 ms or "
                "shorter), or raise --max-log-gb")


def _max_log_bytes(args: argparse.Namespace, share: int = 1) -> int:
    """The log cap [bytes] from --max-log-gb (default 2 GB), divided among `share` runs."""
    gb = args.max_log_gb
    if gb is None:
        return DEFAULT_MAX_LOG_BYTES // share
    if not (math.isfinite(gb) and gb > 0):
        raise UsageError(f"--max-log-gb must be a positive number of gigabytes, got {gb:g}")
    return int(gb * 1e9) // share


def _check_budget(scenario: Scenario, cap: int, cap_name: str = "--max-log-gb") -> None:
    """Refuse a run whose log cannot fit in `cap` before any planning: exactly with an explicit
    --dt, and as a lower bound (dt = 1 ms, the longest automatic period) without one. The
    Runner checks again once the automatic period is known."""
    dt = scenario.dt if scenario.dt is not None else AUTO_DT_MAX
    try:
        check_log_budget(scenario.total_time(), min([dt, *_event_dts(scenario)]), _robot(scenario.robot).nq, cap,
                         hint=CLI_HINT if scenario.dt is not None else AUTO_DT_HINT, cap_name=cap_name)
    except LogBudgetError as exc:
        raise UsageError(str(exc)) from None


def _runner(scenario: Scenario, cap: int, cap_name: str = "--max-log-gb") -> Runner:
    try:
        runner = Runner(scenario, max_log_bytes=cap)
    except LogBudgetError as exc:  # the automatic period turned out shorter than 1 ms
        raise UsageError(exc.sentence(CLI_HINT, cap_name)) from None
    except ValueError as exc:  # e.g. a q0 of the wrong length for this robot
        raise UsageError(str(exc)) from None
    if runner.n_steps < 1:
        raise UsageError(f"the run lasts {scenario.total_time():g} s, less than one control period "
                         f"(dt = {runner.dt:g} s): nothing would be simulated; give a longer --duration or "
                         "--hold-time")
    return runner


def _simulate(scenario: Scenario, cap: int, show_progress: bool, desc: str = "run",
              cap_name: str = "--max-log-gb") -> RunResult:
    """Run `scenario` to its end with a progress bar (see `progress`); RunInterrupted on Ctrl-C.

    The ticks are the ones `Runner.run` does, in chunks of `PROGRESS_EVERY_S` simulated
    seconds (the log is the same, bit for bit).
    """
    runner = _runner(scenario, cap, cap_name)
    chunk = max(1, int(round(PROGRESS_EVERY_S / runner.dt)))
    t0 = time.perf_counter()
    try:
        with progress.bar(round(scenario.total_time(), 6), desc, "s sim", forced=show_progress,
                          bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:g} s simulated "
                                     "[{elapsed}<{remaining}]") as bar:
            while not runner.done:
                runner.advance(chunk)
                bar.update(round(runner.sim.t, 6) - bar.n)
    except KeyboardInterrupt:
        raise RunInterrupted(RunResult(runner, time.perf_counter() - t0)) from None
    except ValueError as exc:  # GainError too: an event whose data check_scenario could not judge
        raise UsageError(_event_failure(runner, exc)) from None
    return RunResult(runner, time.perf_counter() - t0)


def _event_failure(runner: Runner, exc: ValueError) -> str:
    """The sentence for an event that could not be applied mid-run (bad input found late:
    e.g. per-joint gains of the wrong length, which need the robot to judge)."""
    k = runner._next_event  # not advanced past the event that raised
    what = "an event"
    if k < len(runner.events):
        what = f"the event at step {runner.events[k].step} ({runner.events[k].kind})"
    return f"{what} cannot be applied: {exc}; the run was stopped at t = {runner.sim.t:.3f} s and nothing was written"


def _check_out(out: str | None, names) -> None:
    if out:
        try:
            check_out_dir(out, names)
        except ExportError as exc:
            raise UsageError(str(exc)) from None


def _print_run(obj: dict[str, Any], result: RunResult) -> None:
    sim_s = len(result.log) * result.runner.dt
    emit(f"{obj['label']} on {obj['robot']} · dt {obj['dt'] * 1e3:g} ms · {sim_s:g} s simulated in "
         f"{obj['sim_wall_s']:.2f} s ({obj['engine']} engine)")
    emit(f"  model: {result.runner.model_label}")
    rows = metric_rows(obj["metrics"])
    width = max(len(k) for k, _ in rows)
    for name, value in rows:
        emit(f"  {name:<{width}}  {value}")
    for w in obj["warnings"]:
        emit(f"warning: {w}")
    if obj["diverged"]:
        emit(f"DIVERGED at t = {obj['diverged_at_s']:.4f} s: {obj['diverged_reason']}")
    if obj.get("files"):
        emit("wrote " + ", ".join(obj["files"]))


# -- compare ----------------------------------------------------------------------------------
def compare_scenarios(changes: dict[str, Any], user_code: list[UserCode] | None = None) -> list[Scenario]:
    """One scenario per compare row, all with the same task `changes` (then one per user file)."""
    rows = [_checked(Scenario(controller=name, gains=dict(gains), **changes)) for name, gains in COMPARE_RUNS]
    return rows + [_checked(Scenario(controller=c.label, user_code=[c], **changes)) for c in user_code or []]


def compare_files(scenarios: list[Scenario]) -> list[str]:
    """The files compare --out writes: label/<each run file> and compare.html."""
    return [f"{scenario_label(s)}/{name}" for s in scenarios for name in RUN_FILES] + ["compare.html"]


def cmd_compare(args: argparse.Namespace) -> int:
    codes = [user_code_arg(v) for v in args.controller]
    bad = [v for v, c in zip(args.controller, codes) if c is None]
    if bad:
        raise UsageError(f"compare --controller takes a controller file (FILE.py or FILE.py:fn), got {bad[0]!r}; "
                         f"the built-in controllers are always in the table")
    scenarios = compare_scenarios(_task_changes(args), [c for c in codes if c is not None])
    # compare holds every run's log until the table and files are made: they share the cap.
    cap = _max_log_bytes(args, share=len(scenarios))
    cap_name = f"--max-log-gb, shared by compare's {len(scenarios)} runs"
    for s in scenarios:
        _check_budget(s, cap, cap_name)
    _check_out(args.out, compare_files(scenarios))
    results = []
    for k, s in enumerate(scenarios, start=1):
        try:
            results.append(_simulate(s, cap, args.progress, f"{scenario_label(s)} {k}/{len(scenarios)}", cap_name))
        except RunInterrupted:
            raise Interrupted(f"stopped during run {k} of {len(scenarios)} ({scenario_label(s)}); nothing was written"
                              + (f" to {args.out}" if args.out else "")) from None
    objs = [run_json(r) for r in results]
    export_error, written = None, []
    if args.out:
        files: dict[str, bytes] = {}
        for obj, result in zip(objs, results):
            files.update({f"{obj['label']}/{name}": data for name, data in export_bundle(result).items()})
        files["compare.html"] = compare_report(results).encode()
        try:
            written = write_files(files, args.out)
        except ExportError as exc:
            export_error = str(exc)
        except KeyboardInterrupt:
            raise Interrupted(f"while writing {args.out}, after every run had finished: nothing was written there "
                              "and the table was not printed") from None
    if args.json:
        if export_error:
            for obj in objs:
                obj["export_error"] = export_error
        emit_json(objs)
    else:
        text_objs = [run_object(r) for r in results]
        emit(format_table(text_objs))
        for obj in text_objs:
            for w in obj["warnings"]:
                emit(f"warning: {obj['label']}: {w}")
        if written:
            emit(f"wrote {len(written)} files to {args.out} (compare.html, one folder per run)")
    if export_error:
        print(f"kuka-lab: error: {export_error} (the results above were printed)", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def format_table(objs: list[dict[str, Any]]) -> str:
    """The compare table as aligned text (label left, numbers right)."""
    n_goals = max(len(o["metrics"]["error_at_goal_m"]) for o in objs)
    rows = [summary_columns(n_goals)] + [summary_cells(o, n_goals) for o in objs]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


__all__ = ["COMPARE_RUNS", "EXIT_DIVERGED", "cmd_compare", "cmd_run", "compare_files", "compare_scenarios",
           "format_table", "register", "run_json"]
