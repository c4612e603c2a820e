"""The Code tab: the source of the running controller when it is a user's file (read-only;
the file reloads on save), else which files there are."""

from __future__ import annotations

from typing import Any

import viser

from kuka_core.user_controller import UserCode

from .user_code import source_markdown


class CodeView:
    """The Code tab's markdown in the current GUI container; `codes`: the user's files by label."""

    def __init__(self, gui: viser.GuiApi, codes: dict[str, UserCode], controller: str) -> None:
        self.codes = codes
        self._shown: tuple[str, str] | None = None  # (controller, sha256) shown
        self.view = gui.add_markdown(self.markdown(None, controller))

    def markdown(self, controller: Any, name: str | None = None) -> str:
        """The source of `controller` if it is a user file, else which files there are."""
        code = getattr(controller, "code", None)
        if code is not None:
            return "<small>The source that is running now (read-only; edit the file, it reloads on save).</small>\n\n" \
                + source_markdown(code)
        files = ", ".join(f"`{label}`" for label in self.codes)
        name = getattr(controller, "name", name)
        return (f"**{name}** is a built-in controller (compiled). Your own controller files appear here when one "
                f"runs: start the dashboard with `kuka-lab serve --controller-file my_controller.py` "
                + (f"(loaded now: {files})." if files else "(none loaded now)."))

    def update(self, controller: Any) -> None:
        """Refresh when the running controller or its version changed (viser's event loop)."""
        code = getattr(controller, "code", None)
        key = (controller.name, code.sha256 if code is not None else "")
        if key != self._shown:
            self._shown = key
            self.view.content = self.markdown(controller)


__all__ = ["CodeView"]
