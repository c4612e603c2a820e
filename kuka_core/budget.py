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
"""

from __future__ import annotations

import math

DEFAULT_MAX_LOG_BYTES = 2_000_000_000
"""The default cap on a run's log and tabulated reference [bytes] (2 GB)."""

FLOAT_BYTES = 8
LOG_FLOATS_FIXED = 13  # t, x, x_des, dx, dx_des (1 + 4·3)
LOG_FLOATS_PER_JOINT = 5  # q, dq, q_des, dq_des, tau
LOG_FLAG_BYTES = 2  # saturated, at_limit
REFERENCE_FLOATS_PER_JOINT = 3  # tabulated joint reference: position, velocity, acceleration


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
    """Control ticks of a run of `total_time` seconds at period `dt` (as `Runner` counts them)."""
    ticks = total_time / dt
    return int(round(ticks)) if math.isfinite(ticks) else 2 ** 63


def check_log_budget(total_time: float, dt: float, n_joints: int, max_bytes: int | None = None,
                     hint: str = API_HINT, cap_name: str = "max_log_bytes") -> int:
    """Raise LogBudgetError unless the log of a `total_time`-second run at `dt` fits in `max_bytes`.

    needed = round(total_time / dt) × `bytes_per_tick(n_joints)`; returns it [bytes]. `hint`
    says how to shorten (the CLI names its flags), `cap_name` how to raise the cap. Checked
    before allocating, so a refusal costs nothing.
    """
    cap = DEFAULT_MAX_LOG_BYTES if max_bytes is None else int(max_bytes)
    n_ticks = ticks_for(total_time, dt)
    needed = log_bytes(n_ticks, n_joints)
    if needed > cap:
        raise LogBudgetError(needed, cap, n_ticks, dt, total_time, int(n_joints), hint, cap_name)
    return needed


__all__ = ["API_HINT", "DEFAULT_MAX_LOG_BYTES", "LogBudgetError", "bytes_per_tick", "check_log_budget",
           "format_bytes", "log_bytes", "ticks_for"]
