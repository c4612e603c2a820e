"""What `run` and `compare` share: the task flags, the scenario checks, the log budget,
the simulation with progress and Ctrl-C, and the run's JSON object.

Everything that can be checked is checked before simulating (the scenario, the log's memory
budget, the --out folder and its file names), so a refusal (exit 2) costs nothing; once a run
has started nothing it computed is lost: a diverged run exits 3 with its JSON and partial
log, a failed --out write still prints the results (with "export_error"), Ctrl-C keeps the
partial log when --out was given.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from .. import progress, strict_json
from ..budget import DEFAULT_MAX_LOG_BYTES, LogBudgetError, check_log_budget
from ..controllers import CONTROLLERS
from ..export import (
    ExportError,
    check_out_dir,
    export_bundle,
    run_files,
    write_files,
)
from ..interrupt import finish_writing, stop_on_ctrl_c
from ..labels import scenario_label
from ..partial_log import PARTIAL_NAME, PartialLog
from ..runner import Runner, RunResult, _event_dts
from ..scenario import Scenario
from ..session import check_scenario
from ..sim import INTEGRATORS, MAX_SUBSTEPS
from ..targets import far_coordinate, far_sentence
from ..user_controller import UserCode, UserCodeError, set_call_guard
from ..watchdog import DEFAULT_CALL_TIMEOUT_S, CallWatchdog
from ._common import UsageError, _robot, note

AUTO_DT_MAX = 1e-3  # the longest control period the automatic choice takes [s]
MIN_SEGMENT_S = 1e-6  # shorter min-jerk segments overflow (1/T⁵ for T ≲ 1e-62) and mean a jump anyway [s]
PROGRESS_EVERY_S = 0.5  # simulated time between progress updates [s]


def _add_task_args(p: argparse.ArgumentParser, out_help: str) -> None:
    from ..robot import ROBOTS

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
    p.add_argument("--no-replay", action="store_true",
                   help="with --out: no replay.html (the 3D replay, a few seconds to build per run)")
    p.add_argument("--json", action="store_true", help="print JSON (a run object; compare: a list)")
    p.add_argument("--max-log-gb", type=float, metavar="GB",
                   help=f"cap on the memory of a run's log [GB = 1e9 bytes] (default {DEFAULT_MAX_LOG_BYTES / 1e9:g}; "
                        "compare shares it among its runs); a longer run is refused before it starts")
    p.add_argument("--progress", action="store_true", help="show progress on stderr even when it is not a terminal "
                   "(on a terminal it appears after 2 s)")
    p.add_argument("--call-timeout", type=float, metavar="S",
                   help=f"your controller file: the longest one call may take before the run is stopped (exit 3, "
                        f"with the file and line it was at) [s] (default {DEFAULT_CALL_TIMEOUT_S:g})")
    p.add_argument("--probe-margin", action="store_true",
                   help="your controller file: compute its stability margin (and, without --dt, the control period) "
                        "by extra calls of your code on a second copy of the module, prints discarded (default: "
                        "not probed; called exactly once per tick)")


class RunInterrupted(Exception):
    """Ctrl-C during a simulation; carries what was computed up to then."""

    def __init__(self, result: RunResult) -> None:
        super().__init__("interrupted")
        self.result = result


# -- run --------------------------------------------------------------------------------------
def run_json(result: RunResult, label: str | None = None) -> dict[str, Any]:
    """The run object for --json: as `export.run_object` (`label`: the run's name among
    others, from `labels.run_labels`), but a non-finite number is null with a "<key>_reason"
    beside it (`strict_json`)."""
    return strict_json.strict({"label": scenario_label(result.scenario) if label is None else label,
                               **result.to_json()})


def _keep_partial(result: RunResult, out: str | None) -> str:
    """After Ctrl-C: write the partial run to `out` if given (a 2nd Ctrl-C meanwhile is said
    and ignored, a 3rd aborts the write); the sentence says what was kept."""
    sim_t, total = result.runner.sim.t, result.scenario.total_time()
    where = f"stopped at t = {sim_t:.3f} s of {total:g} s"
    if not out:
        return f"{where}; nothing was written (with --out DIR the partial log is kept)"
    rows = f"the {len(result.log):,} rows done so far"
    say(f"{where}; writing {rows} to {out}…")
    try:
        with finish_writing(f"{rows} to {out}"):
            write_files(export_bundle(result, replay=False), out)  # (no replay.html: after Ctrl-C the user wants out, and it is the slow file)
        remove_partial(out)
    except ExportError as exc:
        return f"{where}; the partial log could not be written: {exc}"
    except KeyboardInterrupt:
        return f"{where}; interrupted again while writing {out}: nothing was written there"
    return (f"{where}; the partial log ({len(result.log)} ticks) was written to {out} "
            f"({', '.join(run_files(replay=False))}; its session.json re-runs the whole run)")


def say(text: str) -> None:
    """One progress line on stderr (`kuka-lab: …`), at once."""
    print(f"kuka-lab: {text}", file=sys.stderr, flush=True)


def user_code_arg(value: str) -> UserCode | None:
    """A --controller value that names a file (`x.py`, `x.py:fn`), read now; None for a name."""
    if not (value.endswith(".py") or ".py:" in value):
        name = value.partition(":")[0]
        if value in CONTROLLERS:
            return None
        if "/" in name or os.sep in name or Path(name).suffix or Path(name).is_file():  # a path, not a name
            raise UsageError(f"--controller {value}: a controller file must end in .py (FILE.py or FILE.py:fn); "
                             f"a built-in controller is one of: {', '.join(CONTROLLERS)}")
        return None
    try:
        return UserCode.from_file(value)
    except UserCodeError as exc:
        raise UsageError(str(exc)) from None


def _add_plant_args(p: argparse.ArgumentParser) -> None:
    """The plant's switches shared by run and sweep (compare runs every law on the default plant)."""
    # (from the laws themselves: the help said computed_torque, which compensates in its own law)
    held = "/".join(name for name, cls in CONTROLLERS.items() if cls.sim_gravity_comp)
    p.add_argument("--no-gravity-comp", action="store_true",
                   help=f"the simulator adds no g(q) (default: on for {held}; the others compensate in their law)")
    p.add_argument("--no-saturate", action="store_true", help="do not clip torques at the effort limits")
    p.add_argument("--joint-limits", choices=["clamp", "ignore"], help="at a joint limit: inelastic stop (default) or ignore")


def _plant_changes(args: argparse.Namespace) -> dict[str, Any]:
    """Scenario fields set by `_add_plant_args`' flags (only those given)."""
    changes: dict[str, Any] = {}
    if args.no_gravity_comp:
        changes["gravity_comp"] = False
    if args.no_saturate:
        changes["saturate"] = False
    if args.joint_limits:
        changes["joint_limits"] = args.joint_limits
    return changes


def _task_changes(args: argparse.Namespace) -> dict[str, Any]:
    """Scenario fields given explicitly by the task flags shared by run and compare."""
    changes: dict[str, Any] = {}
    if args.robot:
        changes["robot"] = args.robot
    if args.goal:
        for k, goal in enumerate(args.goal, start=1):
            far = far_coordinate(goal)
            if far is not None:
                raise UsageError(f"--goal {k}: {far_sentence(far, 'goals')}")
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
    if args.substeps is not None and args.substeps > MAX_SUBSTEPS:  # (SimOptions.validate's bound, as --substeps)
        raise UsageError(f"--substeps must be 1…{MAX_SUBSTEPS} physics steps per control tick, got {args.substeps}")
    for name in ("dt", "integrator", "substeps", "engine", "rotor_inertia", "controller_model"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.joint_damping:
        changes["joint_damping"] = True
    if args.probe_margin:
        changes["probe_margin"] = True
    return changes


def _call_timeout(args: argparse.Namespace) -> float:
    """--call-timeout [s] (default 1 s), checked."""
    s = args.call_timeout
    if s is None:
        return DEFAULT_CALL_TIMEOUT_S
    if not (math.isfinite(s) and s > 0):
        raise UsageError(f"--call-timeout must be a positive number of seconds, got {s:g}")
    return float(s)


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
    # 1e308 GB is a finite cap whose bytes overflow a float: any cap past 2^63 B is no cap
    # at all (the memory available still is, `budget.check_log_budget`).
    return int(min(gb * 1e9, 2.0 ** 63)) // share


def _check_budget(scenario: Scenario, cap: int, cap_name: str = "--max-log-gb", with_files: bool = False,
                  available: int | None = -1) -> None:
    """Refuse a run whose log cannot fit in `cap`, or that does not fit in the memory
    `available` (default: this machine's now; `with_files`: its --out files too), before any
    planning: exactly with an explicit --dt, and as a lower bound (dt = 1 ms, the longest
    automatic period) without one. The Runner checks again once the automatic period is known."""
    dt = scenario.dt if scenario.dt is not None else AUTO_DT_MAX
    try:
        check_log_budget(scenario.total_time(), min([dt, *_event_dts(scenario)]), _robot(scenario.robot).nq, cap,
                         hint=CLI_HINT if scenario.dt is not None else AUTO_DT_HINT, cap_name=cap_name,
                         with_files=with_files, available=available)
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


@contextlib.contextmanager
def user_code_guard(watchdog: CallWatchdog | None) -> Iterator[None]:
    """While a user's code may run (its import, its calls): everything it prints goes to
    stderr — sys.stdout and file descriptor 1 both (a print, os.write(1, …), a C printf) —
    so --json's stdout holds the JSON only; and each call is under `watchdog`'s time limit.
    No cost per call beyond the watchdog's (the streams are swapped once, around the run)."""
    if watchdog is None:
        yield
        return
    sys.stdout.flush()
    try:
        saved = os.dup(1)
        os.dup2(2, 1)
    except OSError:  # no fd 1 or 2 (an embedding host): the Python-level redirect still holds
        saved = -1
    set_call_guard(watchdog.guard)
    try:
        with contextlib.redirect_stdout(sys.stderr), watchdog.armed():
            yield
    finally:
        set_call_guard(None)
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.flush()
        if saved >= 0:
            os.dup2(saved, 1)
            os.close(saved)


def _simulate(scenario: Scenario, cap: int, show_progress: bool, desc: str = "run",
              cap_name: str = "--max-log-gb", call_timeout: float = DEFAULT_CALL_TIMEOUT_S,
              keeping: Callable[[Runner], str] | None = None, stream_to: str | None = None) -> RunResult:
    """Run `scenario` to its end with a progress bar (see `progress`); RunInterrupted on Ctrl-C.

    The ticks are the ones `Runner.run` does, in chunks of `PROGRESS_EVERY_S` simulated
    seconds (the log is the same, bit for bit). A scenario with a user's code runs it under
    `user_code_guard` (prints to stderr, `call_timeout` [s] per call). Ctrl-C
    (`interrupt.stop_on_ctrl_c`): the run stops at the next tick, saying at once what will be
    kept (`keeping(runner)`); a second one stops it at once. With user code and `stream_to`
    (run's --out), the log is also streamed to `partial_log.PARTIAL_NAME` there as it goes,
    for an exit nothing can catch (os._exit); the caller removes it once the files are written.
    """
    runner: Runner | None = None
    t0 = time.perf_counter()

    def describe() -> str:
        return keeping(runner) if keeping is not None and runner is not None else ""

    user = bool(scenario.embedded_code())
    with stop_on_ctrl_c(describe) as stop, user_code_guard(CallWatchdog(call_timeout) if user else None):
        runner = _runner(scenario, cap, cap_name)  # (imports the user's file: its failures are exit 2)
        chunk = max(1, int(round(PROGRESS_EVERY_S / runner.dt)))
        stream = _partial_log(runner, stream_to) if user and stream_to else None
        t0 = time.perf_counter()
        try:
            with progress.bar(round(scenario.total_time(), 6), desc, "s sim", forced=show_progress,
                              bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:g} s simulated "
                                         "[{elapsed}<{remaining}]") as bar:
                stop.soft = True  # from here a 1st Ctrl-C stops at the next tick, the log intact
                while not runner.done and not stop.requested:
                    runner.advance(chunk)
                    if stream is not None:
                        stream.flush()
                    bar.update(round(runner.sim.t, 6) - bar.n)
                stop.soft = False
                interrupted = runner.interrupted or stop.requested
        except KeyboardInterrupt:  # a 2nd Ctrl-C: at once, wherever the tick was (the log keeps whole rows)
            raise RunInterrupted(RunResult(runner, time.perf_counter() - t0)) from None
        except ValueError as exc:  # GainError too: an event whose data check_scenario could not judge
            raise UsageError(_event_failure(runner, exc)) from None
        finally:
            if stream is not None:
                stream.close()
    if interrupted:
        raise RunInterrupted(RunResult(runner, time.perf_counter() - t0))
    return RunResult(runner, time.perf_counter() - t0)


def _partial_log(runner: Runner, out: str) -> PartialLog | None:
    try:
        return PartialLog(runner.log, out)
    except OSError as exc:  # (check_out_dir passed: a full disk, a race) the run goes on, unstreamed
        note(f"cannot stream the log to {out} as the run goes ({exc.strerror or exc}); it is written at the end")
        return None


def remove_partial(out: str | None) -> None:
    """Remove the streamed log (`PartialLog`) once the run's own files are written."""
    if out:
        with contextlib.suppress(OSError):
            (Path(out) / PARTIAL_NAME).unlink(missing_ok=True)


def keeping_rows(out: str | None) -> Callable[[Runner], str]:
    """What a Ctrl-C keeps of one run, for the message printed at the press."""
    def describe(runner: Runner) -> str:  # (the count comes once stopped: a compiled block updates it at its end)
        return f"then writing the rows done so far to {out}" if out else "nothing will be written (no --out)"
    return describe


def _event_failure(runner: Runner, exc: ValueError) -> str:
    """The sentence for an event that could not be applied mid-run (bad input found late:
    e.g. per-joint gains of the wrong length, which need the robot to judge)."""
    k = runner._next_event  # not advanced past the event that raised
    what = "an event"
    if k < len(runner.events):
        what = f"the event at step {runner.events[k].step} ({runner.events[k].kind})"
    return f"{what} cannot be applied: {exc}; the run was stopped at t = {runner.sim.t:.3f} s and nothing was written"


def _check_out(out: str | None, names: Iterable[str]) -> None:
    """Refuse an --out folder the files `names` could not be written to (before simulating)."""
    if out is not None:
        if not out.strip():
            raise UsageError(f"--out needs a folder name, got {out!r}")
        try:
            check_out_dir(out, names)
        except ExportError as exc:
            raise UsageError(str(exc)) from None


