"""`kuka-lab run --controller NAME|FILE.py … | --session FILE`: one controller on a task."""

from __future__ import annotations

import argparse
import sys
from typing import Any

import msgspec

from .. import native
from ..controllers import CONTROLLERS
from ..events import ControllerEvent
from ..export import (
    ExportError,
    export_bundle,
    run_files,
    run_object,
    write_files,
)
from ..interrupt import STOP, finish_writing
from ..report import metric_rows
from ..runner import RunResult
from ..scenario import Scenario, ScenarioError
from ..session import SessionError, read_session
from ..user_controller import UserCode
from ._common import EXIT_CODES, EXIT_FAILED, Interrupted, UsageError, emit, emit_json, note
from ._task import (
    RunInterrupted,
    _add_plant_args,
    _add_task_args,
    _call_timeout,
    _check_budget,
    _check_out,
    _checked,
    _keep_partial,
    _max_log_bytes,
    _parse_gains,
    _plant_changes,
    _simulate,
    _task_changes,
    keeping_rows,
    remove_partial,
    run_json,
    user_code_arg,
)

EXIT_OK, EXIT_DIVERGED = 0, 3

RUN_EPILOG = f"""--no-damping: "damping not allowed", the seed's second case: impedance drops its joint
damping term -D*dq (gains joint_damping=false); for every controller it also keeps the
model's viscous joint damping off (it is off by default; contradicts --joint-damping).
--session FILE (or a folder holding session.json) re-runs a saved run bit for bit; flags
given with it override the session's values. With a different --controller or --robot
only what the session set itself carries over (not its gains if the controller changes);
default gains and the control period are then those of the new choice.

{EXIT_CODES}"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `run` to the kuka-lab parser."""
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
    _add_plant_args(run)
    run.add_argument("--session", metavar="FILE", help="re-run a session.json (flags given too override it)")
    _add_task_args(run, "write session.json, log.csv, log.npz, run.json, report.html and replay.html there")
    run.set_defaults(func=cmd_run)



def cmd_run(args: argparse.Namespace) -> int:
    scenario = _run_scenario(args)
    cap = _max_log_bytes(args)
    timeout = _call_timeout(args)
    _check_out(args.out, run_files(not args.no_replay))
    _check_budget(scenario, cap, with_files=args.out is not None)
    try:
        result = _simulate(scenario, cap, args.progress, call_timeout=timeout, keeping=keeping_rows(args.out),
                           stream_to=args.out)
    except RunInterrupted as stop:
        raise Interrupted(_keep_partial(stop.result, args.out)) from None
    obj = run_json(result)
    export_error = interrupted = None
    if args.out:
        try:  # a Ctrl-C now is said and the write finishes; a 2nd aborts it (rolled back): the metrics print anyway
            with finish_writing(f"the finished run to {args.out}"):
                obj["files"] = [str(p) for p in write_files(export_bundle(result, replay=not args.no_replay), args.out)]
            remove_partial(args.out)
        except ExportError as exc:
            obj["export_error"] = export_error = str(exc)
        except KeyboardInterrupt:
            obj["export_error"] = export_error = f"interrupted while writing {args.out}: nothing was written there"
            interrupted = f"while writing {args.out}, after the run had finished: nothing was written there; the " \
                          f"metrics were printed"
        else:
            if STOP.presses:
                interrupted = f"during the export to {args.out}, which was finished all the same; the metrics were printed"
    if args.json:
        emit_json(obj)
    else:
        _print_run({**run_object(result), "files": obj.get("files")}, result)
    if interrupted:
        raise Interrupted(interrupted)
    if export_error:  # after the results: they are printed, only the files are missing
        print(f"kuka-lab: error: {export_error} (the results above were printed)", file=sys.stderr)
    if result.diverged:
        return EXIT_DIVERGED
    return EXIT_FAILED if export_error else EXIT_OK


def _allow_embedded_code(session_codes: list[UserCode], given: UserCode | None, allow: bool, where: str) -> None:
    """Refuse to execute a session's embedded source unless --allow-code, or the user named
    the same file (same SHA-256) with --controller."""
    for code in session_codes:
        if allow or (given is not None and given.sha256 == code.sha256):
            continue
        raise UsageError(f"{where} embeds the source of {code.label} (sha256 {code.sha256[:12]}…); running it executes "
                         f"that code: pass --allow-code if you trust it, or --controller with the same file")


def _with_file(raw: Scenario, given: UserCode) -> Scenario:
    """A session's scenario with the user's file `given` (--controller FILE.py) as its controller:
    it replaces an embedded file of the same label, and every version of that label the
    session's events would hot-reload (so the given file runs throughout); embedded files no
    event switches to any more are dropped (they would never run)."""
    events = [msgspec.structs.replace(e, data=msgspec.structs.replace(e.data, code=None))
              if isinstance(e, ControllerEvent) and e.data.name == given.label and e.data.code is not None else e
              for e in raw.typed().events]
    named = {e.data.name for e in events if isinstance(e, ControllerEvent)}
    kept = [c for c in raw.user_code if c.label != given.label and c.label in named]
    return msgspec.structs.replace(raw, controller=given.label, user_code=[given, *kept], events=events)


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
        recorded = session.scenario.user_controller(given.label) if given is not None else None
        # A file other than the one recorded under its label (another pd.py) replaces it.
        override = given is not None and (recorded is None or recorded.sha256 != given.sha256)
        raw = _with_file(session.scenario, given) if given is not None and override else session.scenario
        try:  # the files and every hot-reloaded version in its events that would run
            embedded = raw.embedded_code()
        except ScenarioError as exc:
            raise UsageError(f"session {args.session}: {exc}") from None
        _allow_embedded_code(embedded, given, args.allow_code, f"session {args.session}")
        new_controller = bool(args.controller) and (args.controller != session.scenario.controller or override)
        if new_controller or (args.robot and args.robot != raw.robot):
            # Only what the session set itself carries over; defaults and dt are the new choice's.
            base = msgspec.structs.replace(raw, controller=args.controller or raw.controller,
                                           gains={} if new_controller else raw.gains)
        else:
            base = msgspec.structs.replace(session, scenario=raw).replay_scenario()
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
    changes.update(_plant_changes(args))
    return _checked(msgspec.structs.replace(base, gains=gains, **changes))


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
        if obj.get("stopped_by") == "user_code":  # not a divergence: the user's code failed
            emit(f"STOPPED at t = {obj['diverged_at_s']:.4f} s by your controller: {obj['diverged_reason']}")
            print(f"kuka-lab: stopped: {obj['diverged_reason']}", file=sys.stderr)
        else:
            emit(f"DIVERGED at t = {obj['diverged_at_s']:.4f} s: {obj['diverged_reason']}")
            print(f"kuka-lab: diverged at t = {obj['diverged_at_s']:.4f} s: {obj['diverged_reason']}", file=sys.stderr)
    if obj.get("files"):
        emit("wrote " + ", ".join(obj["files"]))
