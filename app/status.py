"""What the status line shows (`Status`), read from the sim loop at the UI's rate."""

from __future__ import annotations

import msgspec


class Status(msgspec.Struct):
    """What the status line shows; all numbers finite."""

    robot: str
    controller: str
    t: float
    dt: float
    rtf: float
    speed: float
    margin: float
    saturated: bool
    at_limit: bool
    paused: bool
    task_running: bool
    diverged: str | None
    diverged_at: float | None
    warnings: list[str]
    generation: int  # bumps when the robot or run is replaced (UI rebuilds what it must)
    task_end: float | None  # when the running task's last goal is due [s]
    ticks: int
    engine: str = "python"  # "native" (compiled tick) or "python"
    model: str = ""  # the model in use: "rotor inertia on · controller model: plant"
    rotor_inertia: bool = False
    stopped_by: str = "diverged"  # why `diverged` is set: "diverged" (a guard) or "user_code" (a user file failed)
    dt_auto: bool = True  # the control period is "auto (stable)"
    controller_model: str = "plant"  # the controller's model in the running run (Scenario.controller_model)
    # ln ρ(A)/dt of the linearised tick over (q, q̇, law state) [1/s] for a law with state
    # (stability.growth_rate; > 0.02 grows); None for a pure law, which the margin covers.
    growth_rate: float | None = None


class ResetReport(msgspec.Struct, frozen=True):
    """What a Reset did, for the note under the Reset button: the run (`generation`) it made,
    whose gains it runs with (`defaults`: the controller's defaults for this arm, else the
    user's), and the period and margin they have there."""

    generation: int
    controller: str
    robot: str
    defaults: bool
    changed: tuple[str, ...]  # the gains that differ from the defaults (names)
    dt: float
    dt_auto: bool
    margin: float


__all__ = ["ResetReport", "Status"]
