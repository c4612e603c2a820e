"""Notifications in the browser tabs: to one tab, to every tab, and to the other tabs when a
viewer's command took effect (the simulation is shared). Every call into viser goes through
`UiCalls` (these are called from the sim thread, the watcher and the export worker too)."""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from typing import Any, Literal

import viser

from .commands import AnyCommand
from .shared_session import describe
from .ui_calls import UiCalls

NoticeColor = Literal["red", "yellow", "blue", "gray"]
NOTICE_COLORS: dict[str, NoticeColor] = {"error": "red", "warning": "yellow", "info": "blue"}
NOTICE_TITLES = {"error": "Error", "warning": "Warning", "info": "Note"}
SHARED_NOTE_EVERY_S = 2.0  # the same "Another viewer …" message from one viewer at most this often [s]


class Notices:
    """Notifications for the tabs of `server` (`running_controller()`: the name the loop runs)."""

    def __init__(self, server: viser.ViserServer, ui: UiCalls, running_controller: Callable[[], str]) -> None:
        self.server, self.ui = server, ui
        self._running_controller = running_controller
        self._shared: dict[tuple[int, str], float] = {}  # (viewer, message) → when it was last told
        # (tab, level, message) → (its card, when it was shown): the cards still up (event loop only)
        self._shown: dict[tuple[int, str, str], tuple[Any, float]] = {}

    def notify(self, level: str, message: str) -> None:
        """A notification in every tab."""
        self.ui.call(self._to_all, level, message)

    def tell(self, client: viser.ClientHandle | None, level: str, message: str) -> None:
        """A notification in one tab (nothing if there is no tab or it has gone)."""
        if client is not None:
            self.ui.call(self._to_one, client, level, message)

    def tell_others(self, actor: viser.ClientHandle | int | None, what: str) -> None:
        """Tell every other tab what `actor` (a tab or its client id) changed."""
        if actor is not None:
            self.ui.call(self._to_others, actor if isinstance(actor, int) else actor.client_id, what)

    def command_applied(self, cmd: AnyCommand) -> None:
        """`SimLoop.on_applied` (sim thread): tell the other tabs what a viewer's command did
        (`shared_session.describe`), once per message and viewer within SHARED_NOTE_EVERY_S
        (a dragged slider applies a command per tick)."""
        if cmd.viewer is None:
            return
        what = describe(cmd, self._running_controller())
        if what is None:
            return
        now = time.monotonic()
        key = (cmd.viewer, what)
        if now - self._shared.get(key, -math.inf) < SHARED_NOTE_EVERY_S:
            return
        self._shared[key] = now
        self.tell_others(cmd.viewer, what)

    # -- on viser's event loop ---------------------------------------------------------------
    def _to_all(self, level: str, message: str) -> None:
        for client in self.server.get_clients().values():
            self._to_one(client, level, message)

    def _to_one(self, client: viser.ClientHandle, level: str, message: str) -> None:
        """One card per message: the same message again while its card is up replaces that
        card (a button pressed ten times on a run that stops at once shows one, not a stack)."""
        color = NOTICE_COLORS.get(level, "gray")
        seconds = 8.0 if level != "error" else 15.0
        now = time.monotonic()
        key = (client.client_id, level, message)
        old = self._shown.pop(key, None)
        if old is not None and now - old[1] < seconds:
            with contextlib.suppress(Exception):  # closed by the user meanwhile
                old[0].remove()
        self._shown = {k: v for k, v in self._shown.items() if now - v[1] < seconds}  # (only cards still up)
        with contextlib.suppress(Exception):  # a client that just left
            self._shown[key] = (client.add_notification(NOTICE_TITLES.get(level, level), message,
                                                        auto_close_seconds=seconds, color=color), now)

    def _to_others(self, actor_id: int, what: str) -> None:
        for client in self.server.get_clients().values():
            if client.client_id != actor_id:
                with contextlib.suppress(Exception):
                    client.add_notification("Shared session", f"Another viewer {what}.", auto_close_seconds=6.0,
                                            color="grape")


__all__ = ["NOTICE_COLORS", "SHARED_NOTE_EVERY_S", "Notices"]
