"""The goals as numbers: one "x, y, z" field per goal, a reachability line, "Reset goals".

A field is applied when the user presses Enter or leaves it (blur), not on every
keystroke: viser's text input sends each keystroke, so typing "0.45" would first move the
goal to 0, then 0.4. viser 1.x has no Python option for that; the least intrusive hook it
supports is a script sent with its own `RunJavascriptMessage` (the mechanism `add_plotly`
uses to ship plotly.js). The script holds back the `input` events of the goal fields only
(recognised by the label in their row, "goal N xyz [m]") and releases one when Enter is pressed or the
field loses focus; viser then sends the whole text once. Every other widget is untouched.

Wiring only: the dashboard gives `on_submit(k, xyz)` (returns a refusal sentence or None)
and `on_reset()`; this module parses what was typed and shows positions and reachability.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence

import numpy as np
import viser
from viser import _messages

from .numbers import parse_number
from .sanitize import PointLike
from .ui_calls import on_event_loop

FIELD_LABEL = "goal {n} xyz [m]"

# Enter/blur commit for the goal fields (see the module docstring). Installed once per
# page; new tabs get it too (viser replays the message to every client that connects).
_SUBMIT_ON_ENTER_JS = r"""
(() => {
  if (window.__kukaGoalFields) return;
  window.__kukaGoalFields = true;
  const PATTERN = /^goal \d+ xyz/;
  // viser's text input is not linked to its <label>: the label is in the same row, so the
  // first ancestor of the input holding a label is that row.
  const isGoalField = (el) => {
    if (!(el instanceof HTMLInputElement)) return false;
    for (let p = el.parentElement, i = 0; p && i < 10; p = p.parentElement, i++) {
      const label = p.querySelector("label");
      if (label) return PATTERN.test(label.textContent.trim());
    }
    return false;
  };
  let releasing = false;
  const release = (el) => {
    releasing = true;
    try { el.dispatchEvent(new Event("input", { bubbles: true })); } finally { releasing = false; }
  };
  // Capture phase on window: runs before React's listener on its root, so React (and
  // viser) never see the keystrokes of a goal field, only the released event.
  window.addEventListener("input", (e) => {
    if (!releasing && isGoalField(e.target)) e.stopImmediatePropagation();
  }, true);
  window.addEventListener("keydown", (e) => {
    if (e.key === "Enter" && isGoalField(e.target)) release(e.target);
  }, true);
  window.addEventListener("focusout", (e) => {
    if (isGoalField(e.target)) release(e.target);
  }, true);
})();
"""


def format_xyz(p: PointLike) -> str:
    """A position [m] as the field shows it: "0.700, 0.200, 0.700" (mm resolution)."""
    return ", ".join(f"{float(v):.3f}" for v in p)


def parse_xyz(text: str, what: str) -> np.ndarray:
    """Three numbers from what a person types ("0.7, 0.2, 0.7", "0.7 0.2 0.7", "[7e-1 …]");
    raises ValueError with one sentence naming `what`, the text and what is allowed."""
    cleaned = text.strip().strip("()[]")
    parts = [p for p in re.split(r"[,;\s]+", cleaned) if p]
    numbers = [parse_number(p) for p in parts]  # (numbers.py: the one rule; here a comma separates)
    if len(parts) != 3 or any(v is None for v in numbers):
        raise ValueError(f"{what} needs three numbers x, y, z in metres, separated by commas or spaces "
                         f"(decimals with a point: e.g. 0.7, 0.2, 0.7), got {text.strip()!r}")
    values = np.array(numbers, dtype=float)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what} must be finite numbers, got {text.strip()!r}")
    return values


class GoalsPanel:
    """The goal widgets in the current GUI container (the panel calls it in one line)."""

    def __init__(self, gui: viser.GuiApi, goals: Sequence[Sequence[float]],
                 notify: Callable[[str, str], None]) -> None:
        self._notify = notify
        self._submit: Callable[[int, np.ndarray], str | None] | None = None
        self._reset: Callable[[], None] | None = None
        self._reach: list[str] = ["reachable"] * len(goals)
        gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=_SUBMIT_ON_ENTER_JS))
        with gui.add_folder("Goals"):
            self.fields = [gui.add_text(FIELD_LABEL.format(n=k + 1), format_xyz(g),
                                        hint="x, y, z of the goal in metres; applied on Enter or when you leave the field")
                           for k, g in enumerate(goals)]
            self.reachability = gui.add_markdown(self._reach_text())
            self.reset_button = gui.add_button("Reset goals", icon=viser.Icon.TARGET, color="gray")  # secondary
        for k, field in enumerate(self.fields):
            def typed(e: viser.GuiEvent[viser.GuiTextHandle], k: int = k) -> None:
                self._typed(k, e.client is not None)
            field.on_update(on_event_loop(typed))  # (ui_calls: viser writes on its loop)
        self.reset_button.on_click(on_event_loop(lambda _e: self._reset() if self._reset is not None else None))

    def on_submit(self, callback: Callable[[int, np.ndarray], str | None]) -> None:
        """`callback(k, xyz)` for a position typed into goal k's field (0-based); it
        returns a sentence when it refuses the position, else None."""
        self._submit = callback

    def on_reset(self, callback: Callable[[], None]) -> None:
        self._reset = callback

    def show(self, k: int, position: PointLike, reachable: bool, gap_m: float | None = None) -> None:
        """Show goal k's position and whether IK reaches it (`gap_m`: how far the closest
        reachable point is [m])."""
        # viser 1.1 defines `value`'s setter apart from its getter, so mypy reads it as read-only.
        self.fields[k].value = format_xyz(position)  # type: ignore[misc]
        self._reach[k] = "reachable" if reachable else (
            "**unreachable**" + ("" if gap_m is None else f", {1e3 * gap_m:.0f} mm out of reach (closest point in grey)"))
        text = self._reach_text()
        if self.reachability.content != text:
            self.reachability.content = text

    def _reach_text(self) -> str:
        return "<br>".join(f"goal {k + 1}: {r}" for k, r in enumerate(self._reach))

    def _typed(self, k: int, by_user: bool) -> None:
        if not by_user or self._submit is None:  # our own `show` writes the field too
            return
        text = self.fields[k].value
        try:
            xyz = parse_xyz(text, f"goal {k + 1}")
        except ValueError as exc:
            self._notify("error", str(exc))  # the field keeps what was typed, to fix it
            return
        refusal = self._submit(k, xyz)
        if refusal is not None:
            self._notify("error", refusal)
