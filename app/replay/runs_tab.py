"""The panel's Replay tab (issue 18's "Runs" tab): open a run, its timeline, its events, pins and the comparison table.

Widgets only (built inside the tab by `Replay`, which wires them): every callback is
`Replay`'s, run on viser's event loop.
"""

from __future__ import annotations

from typing import Final

import viser

from .clock import SPEEDS
from .compare import MAX_REFERENCES, table_html
from .upload import UPLOAD_CAP_BYTES

SECONDARY: Final = "gray"
SPEED_LABELS = {f"{s:g}×": s for s in SPEEDS}


class RunsTab:
    """The Replay tab's widgets on `gui` (call inside the tab's context)."""

    def __init__(self, gui: viser.GuiApi, cap: int = UPLOAD_CAP_BYTES) -> None:
        gui.add_markdown(f"<small>Open a recorded run (an exported zip, up to {cap / 1e6:.0f} MB) to replay it from "
                         "its log: nothing is re-simulated and no code runs. The live run pauses meanwhile.</small>")
        self.upload = gui.add_upload_button("Open run", icon=viser.Icon.FOLDER_OPEN, color=SECONDARY,
                                            mime_type="*/*", hint="An exported run: a .zip of session.json + log.npz")
        self.opened = gui.add_dropdown("Opened run", ("—",), initial_value="—", visible=False)
        with gui.add_folder("Timeline") as self.replay_folder:
            self.title = gui.add_markdown("<small>Live run (no replay).</small>")
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self.time = gui.add_slider("Time [s]", min=0.0, max=1.0, step=0.001, initial_value=0.0, disabled=True)
            self.speed = gui.add_dropdown("Replay speed", tuple(SPEED_LABELS), initial_value="1×", disabled=True)
            self.steps = gui.add_button_group("Step a frame", ("◀ back", "forward ▶"))
            self.continue_here = gui.add_button("Continue from here", icon=viser.Icon.PLAYER_PLAY, disabled=True,
                                                hint="A live run from this tick: the replayed q, q̇, the law's "
                                                     "state and the settings in force (the goals not yet due)")
            self.back_to_live = gui.add_button("Back to live", icon=viser.Icon.PLAYER_TRACK_NEXT, color=SECONDARY,
                                               disabled=True)
            self.events = gui.add_html("<small>No events.</small>")
        with gui.add_folder("Compare"):
            self.pin = gui.add_button("Pin as reference", icon=viser.Icon.PIN, color=SECONDARY,
                                      hint="The run shown now (live or replayed) becomes a reference: dashed in "
                                           "the plots, a translucent ghost arm, a column in the table")
            self.clear = [gui.add_button(f"Clear reference {k + 1}", icon=viser.Icon.X, color=SECONDARY, visible=False)
                          for k in range(MAX_REFERENCES)]
            self.table = gui.add_html(table_html([]))

    def set_replaying(self, on: bool) -> None:
        """Enable the timeline's widgets while a recorded run is shown."""
        for w in (self.play, self.time, self.speed, self.continue_here, self.back_to_live):
            w.disabled = not on


__all__ = ["SPEED_LABELS", "RunsTab"]
