"""The memory budget of a run's log, checked before anything is allocated.

A headless run preallocates its whole log (`experiment.Log`) and tabulates its reference
trajectory for every tick, so a tiny `dt` or a huge segment time asks for memory in
proportion to the number of ticks, n_ticks = total time / dt. Per tick, for an arm with n
joints, that is

    log:        (1 + 5n + 12) float64 + 2 bool   = 8·(13 + 5n) + 2 bytes   (386 B for n = 7)
    reference:   3·n float64 (position, velocity, acceleration of a joint-space plan;
                 a task-space plan tabulates 3·3, less)          = 24·n bytes   (168 B for n = 7)

so `log_bytes(n_ticks, 7)` = 554 B per tick (the measured growth of a run is 553–572 B
per extra tick, see the README). The cap is the same fixed number on every machine — not
a fraction of this machine's free memory — so a session valid here is valid everywhere:
`DEFAULT_MAX_LOG_BYTES` = 2 GB (decimal, 2·10⁹ bytes), about 3.6 million ticks: an hour of
simulated time at 1 kHz on a 7-joint arm. `--max-log-gb` (CLI) and `max_log_bytes`
(`Runner`, `run_scenario`) change it.

A cap above what this machine has cannot be met, so a second rule applies at the start of
every run: the memory it needs must be at most the memory available then
(`available_memory_bytes`: Linux's MemAvailable, the memory that can be allocated without
swapping). A run needs its log; a run whose files are built in memory (`--out`) needs
`EXPORT_FIXED_BYTES` + `EXPORT_BYTES_PER_TICK` per tick more (log.csv, log.npz, report.html
as bytes, and the peaks while they are formatted). Both rules refuse with `LogBudgetError` before allocating.
"""

from __future__ import annotations

import math
from pathlib import Path

DEFAULT_MAX_LOG_BYTES = 2_000_000_000
"""The default cap on a run's log and tabulated reference [bytes] (2 GB)."""

FLOAT_BYTES = 8
LOG_FLOATS_FIXED = 13  # t, x, x_des, dx, dx_des (1 + 4·3)
LOG_FLOATS_PER_JOINT = 5  # q, dq, q_des, dq_des, tau
LOG_FLAG_BYTES = 2  # saturated, at_limit
REFERENCE_FLOATS_PER_JOINT = 3  # tabulated joint reference: position, velocity, acceleration
EXPORT_BYTES_PER_TICK = 4000
"""Memory the files of a run need while they are built, per tick [bytes], for 7 joints: an
upper bound (the measured growth of `export_bundle`'s peak is 1.0–1.6 kB per tick between
3 000 and 15 000 ticks, log.csv's text alone 0.86 kB; tests/test_strict_inputs.py measures
it with tracemalloc)."""
EXPORT_FIXED_BYTES = 64_000_000
"""Memory the files of any run need besides the per-tick part [bytes] (the report's figures:
a peak of 40 MB measured at 3 000 ticks, after plotly is imported)."""
INT64_TICKS = 2 ** 63  # the most ticks a run can count (a tick index is an int64 in both engines)


API_HINT = "use a larger dt or a shorter segment_time / hold_time / duration"


class LogBudgetError(ValueError):
    """A run whose log would exceed the cap; the message says how much, the cap and how to shorten.

    Attributes: needed_bytes, max_bytes, n_ticks, dt [s], total_time [s], n_joints;
    `sentence(hint, cap_name)` words the same refusal for another interface (the CLI's flags).
    """

    def __init__(self, needed_bytes: int, max_bytes: int, n_ticks: int, dt: float, total_time: float,
                 n_joints: int, hint: str = API_HINT, cap_name: str = "max_log_bytes") -> None:
        self.needed_bytes, self.max_bytes, self.n_ticks = needed_bytes, max_bytes, n_ticks
        self.dt, self.total_time, self.n_joints = dt, total_time, n_joints
        super().__init__(self.sentence(hint, cap_name))

    def sentence(self, hint: str = API_HINT, cap_name: str = "max_log_bytes") -> str:
        if self.n_ticks >= INT64_TICKS:
            return f"{too_many_ticks(self.total_time, self.dt)}; {hint.split(', or raise')[0]}"
        per_tick = bytes_per_tick(self.n_joints)
        fit_s = self.max_bytes // per_tick * self.dt
        ticks = f"{self.n_ticks:,}" if self.n_ticks < 10 ** 15 else f"{float(self.n_ticks):.3g}"
        return (f"the log of this run would need {format_bytes(self.needed_bytes)} ({ticks} ticks of "
                f"{self.dt:g} s over {self.total_time:g} s, {per_tick} B each), over the "
                f"{format_bytes(self.max_bytes)} cap ({cap_name}); {hint} (at this dt at most {fit_s:.4g} s of "
                "simulated time fit)")


def bytes_per_tick(n_joints: int) -> int:
    """Bytes one control tick costs: its log row 8·(13 + 5n) + 2 plus its tabulated reference 24·n."""
    n = int(n_joints)
    return FLOAT_BYTES * (LOG_FLOATS_FIXED + (LOG_FLOATS_PER_JOINT + REFERENCE_FLOATS_PER_JOINT) * n) + LOG_FLAG_BYTES


def log_bytes(n_ticks: int, n_joints: int) -> int:
    """Memory of a headless run's log plus its tabulated reference for `n_ticks` ticks [bytes]."""
    return int(n_ticks) * bytes_per_tick(n_joints)


def format_bytes(n: float) -> str:
    """Decimal units, 3 significant digits: 554 B, 23.2 MB, 6.65 TB."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def ticks_for(total_time: float, dt: float) -> int:
    """Control ticks of a run of `total_time` seconds at period `dt` (as `Runner` counts them);
    `INT64_TICKS` for a count past int64 (or infinite), which no run can reach."""
    ticks = total_time / dt
    return min(int(round(ticks)), INT64_TICKS) if math.isfinite(ticks) else INT64_TICKS


def too_many_ticks(total_time: float, dt: float) -> str:
    """The sentence for a run whose tick count total_time / dt is at least 2^63 (or infinite)."""
    return (f"a run of {total_time:g} s at dt = {dt:g} s is longer than any run can count (more than 2^63 ≈ "
            f"{float(INT64_TICKS):.3g} control ticks)")


def available_memory_bytes() -> int | None:
    """The memory this process can allocate now without swapping [bytes]: MemAvailable from
    /proc/meminfo (Linux), else psutil's `virtual_memory().available` where psutil is
    installed; None where neither says (then only the cap applies)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024  # (the file's unit is kB = 1024 B)
    except (OSError, ValueError, IndexError):
        pass
    try:
        import psutil  # type: ignore[import-untyped, unused-ignore]  # (optional: a test dependency only)
    except ImportError:
        return None
    return int(psutil.virtual_memory().available)


class MemoryBudgetError(LogBudgetError):
    """A run under the cap that needs more memory than this machine has available now."""

    def __init__(self, needed_bytes: int, available_bytes: int, max_bytes: int, n_ticks: int, dt: float,
                 total_time: float, n_joints: int, with_files: bool, hint: str = API_HINT,
                 cap_name: str = "max_log_bytes") -> None:
        self.available_bytes, self.with_files = available_bytes, with_files
        super().__init__(needed_bytes, max_bytes, n_ticks, dt, total_time, n_joints, hint, cap_name)

    def sentence(self, hint: str = API_HINT, cap_name: str = "max_log_bytes") -> str:
        per_tick = bytes_per_tick(self.n_joints) + (EXPORT_BYTES_PER_TICK if self.with_files else 0)
        fixed = EXPORT_FIXED_BYTES if self.with_files else 0
        what = (f"its log and files, {format_bytes(fixed)} and {per_tick} B per tick" if self.with_files
                else f"its log, {per_tick} B per tick")
        fit_s = max(self.available_bytes - fixed, 0) // per_tick * self.dt
        return (f"this run would need {format_bytes(self.needed_bytes)} of memory ({what}, {self.n_ticks:,} ticks of "
                f"{self.dt:g} s), more than the {format_bytes(self.available_bytes)} available on this machine now "
                f"(under the {format_bytes(self.max_bytes)} cap, {cap_name}, but a run must also fit in memory); "
                f"{hint.split(', or raise')[0]} (at most {fit_s:.4g} s of simulated time fit), or free memory")


def check_log_budget(total_time: float, dt: float, n_joints: int, max_bytes: int | None = None,
                     hint: str = API_HINT, cap_name: str = "max_log_bytes", with_files: bool = False,
                     available: int | None = -1) -> int:
    """Raise LogBudgetError unless the log of a `total_time`-second run at `dt` fits in
    `max_bytes`, and MemoryBudgetError unless the run fits in the memory available now.

    needed = round(total_time / dt) × `bytes_per_tick(n_joints)` ≤ cap; returns it [bytes].
    needed + (`with_files`: `EXPORT_FIXED_BYTES` + ticks × `EXPORT_BYTES_PER_TICK`) ≤ `available` (default: measured
    now, `available_memory_bytes`; None: not checked). `hint` says how to shorten (the CLI
    names its flags), `cap_name` how to raise the cap. Checked before allocating, so a
    refusal costs nothing.
    """
    cap = DEFAULT_MAX_LOG_BYTES if max_bytes is None else int(max_bytes)
    n_ticks = ticks_for(total_time, dt)
    needed = log_bytes(n_ticks, n_joints)
    if needed > cap or n_ticks >= INT64_TICKS:
        raise LogBudgetError(needed, cap, n_ticks, dt, total_time, int(n_joints), hint, cap_name)
    memory = needed + (EXPORT_FIXED_BYTES + n_ticks * EXPORT_BYTES_PER_TICK if with_files else 0)
    free = available_memory_bytes() if available == -1 else available
    if free is not None and memory > free:
        raise MemoryBudgetError(memory, free, cap, n_ticks, dt, total_time, int(n_joints), with_files, hint,
                                cap_name)
    return needed


__all__ = ["API_HINT", "DEFAULT_MAX_LOG_BYTES", "EXPORT_BYTES_PER_TICK", "EXPORT_FIXED_BYTES", "INT64_TICKS", "LogBudgetError",
           "MemoryBudgetError", "available_memory_bytes", "bytes_per_tick", "check_log_budget", "format_bytes",
           "log_bytes", "ticks_for", "too_many_ticks"]
