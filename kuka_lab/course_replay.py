"""The course viewer's timeline: the last `simulate_robot` run played back from its log.

After a run the viewer shows a "Replay of the last run" folder: a time slider to scrub, Play /
Pause, a speed (0.1×–4×) and a step of one displayed frame back or forward (1/30 s of the
run, the dashboard's replay frame). Nothing is simulated again: the arm is posed from the
log's q row at the chosen time (the last row at or before it, the dashboard's `ReplayClock`),
so what is shown is what ran.

    controls = ReplayControls(server, show_q, ui)
    controls.load(t, q, "pd_controller")      # t: (N,) [s], q: (N, 7) [rad]
    controls.show(2.5)                         # the arm at t = 2.5 s (the slider moves too)
    controls.play(speed=2.0); controls.pause()

The playing thread advances the clock by speed × the wall time since its last frame (at most
`FRAME_S` apart), so a slow browser drops frames, never slows the clock. Every write into
viser goes through `UiCalls` (viser's event loop), as in the dashboard.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
from kuka_lab_app.replay.clock import SPEEDS, ReplayClock
from kuka_lab_app.ui_calls import UiCalls

FRAME_S = 1.0 / 30.0  # wall time between two replayed frames [s]
SPEED_LABELS = {f"{v:g}×": v for v in SPEEDS}


class ReplayControls:
    """The timeline widgets and the playing thread for one viewer (see the module docstring)."""

    def __init__(self, server: viser.ViserServer, show_q: Callable[[np.ndarray], Any], ui: UiCalls) -> None:
        self._show_q, self._ui = show_q, ui
        self._clock = ReplayClock(np.zeros(1))
        self._q = np.zeros((1, 7))
        self._lock = threading.Lock()
        self._playing = threading.Event()
        self._generation = 0  # a play's number: a pause or a new play ends the older one
        gui = server.gui
        self.folder = gui.add_folder("Replay of the last run", expand_by_default=True, visible=False)
        with self.folder:
            self.status = gui.add_markdown("")
            self.slider = gui.add_slider("t [s]", min=0.0, max=1.0, step=1e-3, initial_value=0.0)
            self.play_button = gui.add_button("Play")
            self.speed = gui.add_dropdown("Speed", tuple(SPEED_LABELS), initial_value="1×")
            self.steps = gui.add_button_group("Step a frame", ("◀", "▶"))
        self.slider.on_update(ui.callback(self._slider_moved))
        self.play_button.on_click(ui.callback(lambda _e: self.pause() if self.playing else self.play()))
        self.steps.on_click(ui.callback(lambda e: self.step(-1 if e.target.value == "◀" else +1)))

    # -- what is replayed ----------------------------------------------------------------------
    def load(self, t: np.ndarray, q: np.ndarray, name: str) -> None:
        """Replay this run from now on: times t (N,) [s] and joint rows q (N, nq) [rad]."""
        if len(t) == 0:
            return
        self.pause()
        with self._lock:
            self._clock = ReplayClock(np.array(t, dtype=float))
            self._q = np.array(q, dtype=float)
            end = self._clock.seek(self._clock.end)
            rows = len(self._q)

        def widgets() -> None:
            self.slider.max = max(end, 1e-3)
            self.slider.value = end  # type: ignore[misc]  # (viser types the setter as read-only: panel.py says why)
            self.status.content = f"`{name}`: {rows} ticks, {end:.3f} s (the arm as it ended)"
            self.folder.visible = True
        self._ui.call(widgets)
        self._ui.wait()  # the timeline is there when simulate_robot returns

    @property
    def time(self) -> float:
        """The replay time shown [s]."""
        return self._clock.time

    @property
    def end(self) -> float:
        """The last logged time [s]."""
        return self._clock.end

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    # -- moving in time --------------------------------------------------------------------------
    def show(self, time_s: float, _generation: int | None = None) -> np.ndarray | None:
        """Pose the arm as it was at `time_s` [s] (clamped to the run) and move the slider
        there; returns the q shown [rad] (None: a play that has ended meanwhile drew nothing)."""
        with self._lock:  # (both draws only queue: the lock is held for microseconds)
            if _generation is not None and _generation != self._generation:
                return None
            shown = self._clock.seek(time_s)
            return self._draw(shown)

    def step(self, frames: int) -> np.ndarray | None:
        """Pause and move `frames` displayed frames (1/30 s of the run each) back (< 0) or forward."""
        self.pause()
        with self._lock:
            return self._draw(self._clock.step(frames))

    def play(self, speed: float | None = None) -> None:
        """Play from the time shown (from the start when at the end) at `speed` × real time
        (default: the Speed dropdown; 0.1–4, else ValueError)."""
        rate = SPEED_LABELS.get(self.speed.value, 1.0) if speed is None else float(speed)
        with self._lock:
            if self._playing.is_set():
                return
            self._clock.set_speed(rate)
            self._clock.play()
            self._generation += 1
            self._playing.set()
            threading.Thread(target=self._run, args=(self._generation,), name="kuka-lab-course-replay",
                             daemon=True).start()
        self._ui.call(setattr, self.play_button, "label", "Pause")

    def pause(self) -> None:
        """Stop playing (the arm stays where it is). The thread ends at its next frame and
        draws nothing more (its generation is over), so no wait is needed here."""
        with self._lock:
            self._generation += 1
            self._playing.clear()
            self._clock.pause()
        self._ui.call(setattr, self.play_button, "label", "Play")

    def _run(self, generation: int) -> None:
        last = time.perf_counter()
        while True:
            time.sleep(FRAME_S)
            now = time.perf_counter()
            with self._lock:
                if generation != self._generation:
                    return
                self._draw(self._clock.advance(now - last))
                last = now
                if self._clock.playing:
                    continue
                self._playing.clear()  # at the end
            self._ui.call(setattr, self.play_button, "label", "Play")
            return

    def _draw(self, time_s: float) -> np.ndarray:
        """(Lock held.) Queue the arm at the clock's row and the slider at `time_s`."""
        q = self._q[self._clock.row].copy()
        self._show_q(q)
        self._ui.latest("replay-slider", lambda: self._set_slider(time_s))
        return q

    def _set_slider(self, time_s: float) -> None:
        self.slider.value = round(time_s, 3)  # type: ignore[misc]  # (its callback sees client None: not a user move)

    def _slider_moved(self, event: viser.GuiEvent[Any]) -> None:
        if event.client is None:  # our own write
            return
        self.pause()
        self.show(float(self.slider.value))


__all__ = ["FRAME_S", "SPEED_LABELS", "ReplayControls"]
