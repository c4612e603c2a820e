"""Real-time pacing: which control ticks are due at a wall-clock time, and how long to sleep.

The sim clock follows the wall clock from an anchor pair (wall₀, t₀) at `speed` sim seconds
per wall second:

    t_due(wall) = t₀ + speed·(wall − wall₀)

A tick starting at sim time t runs once its midpoint is due, t + dt/2 ≤ t_due, so the number
of ticks due from the current sim time t is ⌊(t_due − t)/dt + ½⌋. When the sim falls more
than `MAX_LAG_S` of wall time behind (the thread was descheduled, a command took long), the
pacer re-anchors at the present instead of racing to catch up: the real-time factor shown
drops below 1 for a moment, and the arm never fast-forwards. Pure arithmetic on the times it
is given (no clock of its own), so it is tested without waiting.
"""

from __future__ import annotations

import math
from collections import deque

MAX_LAG_S = 0.1  # wall seconds behind before re-anchoring the pacing clock


class Pacer:
    """The anchor of the sim clock to the wall clock, at `speed` (finite, > 0)."""

    def __init__(self, speed: float = 1.0) -> None:
        self.speed = speed
        self.anchor_wall = 0.0
        self.anchor_sim = 0.0

    def anchor(self, wall: float, sim_t: float) -> None:
        """Sim time `sim_t` [s] is due at wall time `wall` [s] from now on."""
        self.anchor_wall, self.anchor_sim = wall, sim_t

    def due(self, wall: float) -> float:
        """t_due = t₀ + speed·(wall − wall₀) [s of sim time]."""
        return self.anchor_sim + (wall - self.anchor_wall) * self.speed

    def ticks_due(self, wall: float, sim_t: float, dt: float) -> int:
        """How many ticks of `dt` [s] from `sim_t` are due at `wall`: ⌊(t_due − t)/dt + ½⌋ ≥ 0.
        More than MAX_LAG_S behind, it re-anchors at (wall, sim_t) and one tick is due."""
        due = self.due(wall)
        if due - sim_t > MAX_LAG_S * self.speed:
            self.anchor(wall, sim_t)  # too far behind: drop the debt rather than race
            due = sim_t + dt
        return max(0, math.floor((due - sim_t) / dt + 0.5))

    def wait_s(self, wall: float, sim_t: float, dt: float) -> float:
        """Wall seconds from `wall` until the tick after `sim_t` is due (≤ 0: due now)."""
        return (sim_t + dt - self.anchor_sim) / self.speed + self.anchor_wall - wall


class RtfMeter:
    """The real-time factor: sim seconds per wall second over the last `size` samples (~2 s),
    one (wall, sim t) sample at most every `every_s` wall seconds."""

    def __init__(self, every_s: float = 0.005, size: int = 400) -> None:
        self.every_s = every_s
        self.samples: deque[tuple[float, float]] = deque(maxlen=size)  # (wall s, sim t s)
        self._last = -math.inf

    def sample(self, wall: float, sim_t: float) -> None:
        if wall - self._last > self.every_s:
            self.samples.append((wall, sim_t))
            self._last = wall

    def clear(self) -> None:
        self.samples.clear()

    def factor(self) -> float:
        """(t₁ − t₀)/(w₁ − w₀) over the kept samples (0 with fewer than two)."""
        s = list(self.samples)
        if len(s) < 2:
            return 0.0
        (w0, t0), (w1, t1) = s[0], s[-1]
        return float((t1 - t0) / (w1 - w0)) if w1 > w0 else 0.0
