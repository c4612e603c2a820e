"""`kuka-lab run` and `kuka-lab compare`: headless experiments from the command line.

Registered into `cli._EXTRA_COMMANDS`; user errors end as one line on stderr and exit 2, a
diverged `run` exits 3 (its JSON still printed, its partial log still written with --out).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from typing import Any

import msgspec

from . import native
from .cli import UsageError
from .controllers import CONTROLLERS
from .experiment import Runner, RunResult, Scenario, ScenarioError
from .export import (
    ExportError,
    check_out_dir,
    export_bundle,
    json_safe,
    run_object,
    write_files,
)
from .report import compare_report, metric_rows, summary_cells, summary_columns
from .session import SessionError, check_scenario, read_session
from .sim import INTEGRATORS
from .user_controller import UserCode, UserCodeError

EXIT_OK, EXIT_USAGE, EXIT_DIVERGED = 0, 2, 3

# compare's rows: (controller, gains); labels come from session.scenario_label.
COMPARE_RUNS: list[tuple[str, dict[str, Any]]] = [
    ("pd", {}), ("rrc", {}), ("impedance", {}), ("impedance", {"joint_damping": False}),
    ("computed_torque", {}), ("osc", {})]

EXIT_CODES = """exit codes:
  0  the run finished (compare: all runs finished, diverged or not; see the diverged column)
  2  bad input: unknown controller or robot, NaN/negative gains, dt <= 0, substeps < 1,
     malformed or newer session file, unwritable --out (nothing is written or overwritten)
  3  run: the simulation diverged; the JSON still has "diverged": true with the time and
     reason, and --out still writes the log up to the last finite state"""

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


def _one_line_errors(func):
    """Print a UsageError as one line and return 2 here rather than in cli.main: under
    `python -m kuka_core.cli` that module is `__main__`, whose UsageError is another class."""

    @functools.wraps(func)
    def wrapper(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except UsageError as exc:
            print(f"kuka-lab: error: {exc}", file=sys.stderr)
            return EXIT_USAGE

    return wrapper


# -- run --------------------------------------------------------------------------------------
@_one_line_errors
def cmd_run(args: argparse.Namespace) -> int:
    scenario = _run_scenario(args)
    _check_out(args.out)
    result = _simulate(scenario)
    obj = run_object(result)
    if args.out:
        obj["files"] = [str(p) for p in _write(export_bundle(result), args.out)]
    if args.json:
        print(json.dumps(obj, allow_nan=False))
    else:
        _print_run(obj, result)
    return EXIT_DIVERGED if result.diverged else EXIT_OK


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
        for note in session.version_notes():
            print(f"kuka-lab: note: {note}; the log may differ in the last bits", file=sys.stderr)
        if session.resolved.engine == "native" and not native.available() and args.engine is None:
            print("kuka-lab: note: the session ran on the native engine, which is not built here; running it on "
                  "the Python engine (same physics, the log differs in the last bits)", file=sys.stderr)
            session.resolved.engine = "python"
        raw = session.scenario
        try:  # the files and every hot-reloaded version in its events
            embedded = raw.embedded_code()
        except ScenarioError as exc:
            raise UsageError(f"session {args.session}: {exc}") from None
        _allow_embedded_code(embedded, given, args.allow_code, f"session {args.session}")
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
        changes["goals"] = [list(g) for g in args.goal]
    if args.segment_time:
        changes["segment_time"] = args.segment_time[0] if len(args.segment_time) == 1 else list(args.segment_time)
    if args.hold_time is not None:
        changes["hold_time"] = args.hold_time
    if args.duration is not None:
        changes["duration"] = args.duration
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
        raise UsageError(f"--gains is not valid JSON ({exc.msg} at character {exc.pos}): {text!r}") from None
    if not isinstance(gains, dict):
        raise UsageError(f'--gains must be a JSON object such as \'{{"P": 100}}\', got {text!r}')
    return gains


def _checked(scenario: Scenario) -> Scenario:
    try:
        check_scenario(scenario)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return scenario


def _simulate(scenario: Scenario) -> RunResult:
    try:
        runner = Runner(scenario)
    except ValueError as exc:  # e.g. a q0 of the wrong length for this robot
        raise UsageError(str(exc)) from None
    return runner.run()


def _check_out(out: str | None) -> None:
    if out:
        try:
            check_out_dir(out)
        except ExportError as exc:
            raise UsageError(str(exc)) from None


def _write(files: dict[str, bytes], out: str) -> list:
    try:
        return write_files(files, out)
    except ExportError as exc:
        raise UsageError(str(exc)) from None


def _print_run(obj: dict[str, Any], result: RunResult) -> None:
    sim_s = len(result.log) * result.runner.dt
    print(f"{obj['label']} on {obj['robot']} · dt {obj['dt'] * 1e3:g} ms · {sim_s:g} s simulated in "
          f"{obj['sim_wall_s']:.2f} s ({obj['engine']} engine)")
    print(f"  model: {result.runner.model_label}")
    rows = metric_rows(obj["metrics"])
    width = max(len(k) for k, _ in rows)
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")
    for w in obj["warnings"]:
        print(f"warning: {w}")
    if obj["diverged"]:
        print(f"DIVERGED at t = {obj['diverged_at_s']:.4f} s: {obj['diverged_reason']}")
    if obj.get("files"):
        print("wrote " + ", ".join(obj["files"]))


# -- compare ----------------------------------------------------------------------------------
def compare_scenarios(changes: dict[str, Any], user_code: list[UserCode] | None = None) -> list[Scenario]:
    """One scenario per compare row, all with the same task `changes` (then one per user file)."""
    rows = [_checked(Scenario(controller=name, gains=dict(gains), **changes)) for name, gains in COMPARE_RUNS]
    return rows + [_checked(Scenario(controller=c.label, user_code=[c], **changes)) for c in user_code or []]


@_one_line_errors
def cmd_compare(args: argparse.Namespace) -> int:
    codes = [user_code_arg(v) for v in args.controller]
    bad = [v for v, c in zip(args.controller, codes) if c is None]
    if bad:
        raise UsageError(f"compare --controller takes a controller file (FILE.py or FILE.py:fn), got {bad[0]!r}; "
                         f"the built-in controllers are always in the table")
    scenarios = compare_scenarios(_task_changes(args), [c for c in codes if c is not None])
    _check_out(args.out)
    results = [_simulate(s) for s in scenarios]
    objs = [run_object(r) for r in results]
    if args.out:
        files: dict[str, bytes] = {}
        for obj, result in zip(objs, results):
            files.update({f"{obj['label']}/{name}": data for name, data in export_bundle(result).items()})
        files["compare.html"] = compare_report(results).encode()
        written = _write(files, args.out)
    if args.json:
        print(json.dumps(json_safe(objs), allow_nan=False))
        return EXIT_OK
    print(format_table(objs))
    for obj in objs:
        for w in obj["warnings"]:
            print(f"warning: {obj['label']}: {w}")
    if args.out:
        print(f"wrote {len(written)} files to {args.out} (compare.html, one folder per run)")
    return EXIT_OK


def format_table(objs: list[dict[str, Any]]) -> str:
    """The compare table as aligned text (label left, numbers right)."""
    n_goals = max(len(o["metrics"]["error_at_goal_m"]) for o in objs)
    rows = [summary_columns(n_goals)] + [summary_cells(o, n_goals) for o in objs]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


__all__ = ["COMPARE_RUNS", "EXIT_DIVERGED", "cmd_compare", "cmd_run", "compare_scenarios", "format_table", "register"]
