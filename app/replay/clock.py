"""The replay clock: which log row a replay shows, and how the time moves (no viser).

The replay time τ [s] lies in [t₀, t_end] of the log's time column t (sorted, one row per
control tick). The row shown at τ is the last one recorded at or before τ:
row(τ) = max{k : t[k] ≤ τ}. Playing advances τ by speed · Δwall (speed in 0.1×…4×) and
stops at t_end. A frame step moves between display frames (`replay_frames`: the first row at
or after each k/FPS seconds, 30 per simulated second), so one step is 1/30 s of the run
whatever its control rate.
"""

from __future__ import annotations

import numpy as np

from kuka_core.replay_html import FPS, replay_frames

SPEED_RANGE = (0.1, 4.0)  # replay speed, simulated seconds per wall second
SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0)


class ReplayClock:
    """The replay time over a log's time column `t` [s] (see the module docstring)."""

    def __init__(self, t: np.ndarray, fps: float = FPS) -> None:
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or len(t) == 0:
            raise ValueError("a replay needs a log with at least one row")
        self.t = t
        self.frames = replay_frames(t, fps)
        self.time = float(t[0])
        self.speed = 1.0
        self.playing = False

    @property
    def start(self) -> float:
        return float(self.t[0])

    @property
    def end(self) -> float:
        return float(self.t[-1])

    @property
    def row(self) -> int:
        """The log row shown at the replay time: the last with t[k] ≤ time."""
        return self.row_at(self.time)

    def row_at(self, time: float) -> int:
        """max{k : t[k] ≤ time}, clamped to the log (0 before its start)."""
        k = int(np.searchsorted(self.t, time + 1e-12, side="right")) - 1
        return min(max(k, 0), len(self.t) - 1)

    def seek(self, time: float) -> float:
        """Go to `time` [s] (clamped to the log); returns the new time."""
        self.time = min(max(float(time), self.start), self.end)
        return self.time

    def set_speed(self, speed: float) -> None:
        """The playback speed (simulated seconds per wall second), 0.1…4; ValueError outside."""
        lo, hi = SPEED_RANGE
        if not (lo <= speed <= hi):
            raise ValueError(f"replay speed must be between {lo:g}× and {hi:g}×, got {speed:g}×")
        self.speed = float(speed)

    def play(self) -> None:
        """Play from the replay time (from the start again when at the end)."""
        if self.time >= self.end:
            self.time = self.start
        self.playing = True

    def pause(self) -> None:
        self.playing = False

    def advance(self, wall_dt: float) -> float:
        """While playing: time += speed · wall_dt [s], pausing at the end. Returns the time."""
        if self.playing and wall_dt > 0:
            self.time = min(self.time + self.speed * wall_dt, self.end)
            if self.time >= self.end:
                self.playing = False
        return self.time

    def frame(self) -> int:
        """The index in `frames` of the display frame at or before the replay time."""
        return max(int(np.searchsorted(self.frames, self.row, side="right")) - 1, 0)

    def step(self, n: int) -> float:
        """Pause and move `n` display frames (negative: back), clamped; returns the time."""
        self.playing = False
        f = min(max(self.frame() + int(n), 0), len(self.frames) - 1)
        self.time = float(self.t[self.frames[f]])
        return self.time


__all__ = ["SPEEDS", "SPEED_RANGE", "ReplayClock"]
