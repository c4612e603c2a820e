"""The one safe place for calls into viser from threads viser does not run itself.

viser's server state is driven by its asyncio event loop. A GUI or scene write (a widget's
`.value`, `.content`, a notification, a scene node's position) pushes a message into a
buffer and then sets an `asyncio.Event` to wake the websocket writers; `asyncio.Event` is not
thread-safe — its `set()` walks the deque of waiters that the event loop appends to — so a
write from another thread while a connection's writer starts waiting raises "RuntimeError:
deque mutated during iteration" now and then (seen from the status update with two tabs
open). The dashboard has several such threads: the UI refresh (`server.py`), the sim thread
(notifications), the file watcher and the export worker; and viser runs ordinary GUI
callbacks on its own thread pool.

So every such call goes through `UiCalls`: `call(fn, *args)` runs `fn` on viser's event loop
(at once when already there; else queued with `call_soon_threadsafe`), `latest(key, fn)`
does the same but keeps only the newest pending call per key (the 40 Hz scene frame must
not pile up behind a busy loop), and `callback(fn)` wraps a GUI callback so viser awaits it
on the event loop instead of running it on its thread pool. Errors in queued calls are
recorded in `errors` (the dashboard's UI errors), never lost.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import threading
import traceback
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

import viser

log = logging.getLogger("kuka_lab.ui_calls")

E = TypeVar("E")


def viewer_id(client: viser.ClientHandle | None) -> int | None:
    """The viser client id of the tab behind an event (None: set from Python, not by a tab)."""
    return None if client is None else client.client_id


def on_event_loop(fn: Callable[[E], Any]) -> Callable[[E], Coroutine[Any, Any, None]]:
    """`fn` as a coroutine function, for a viser callback: viser awaits it on its event loop
    (a plain function it runs on its thread pool), so what `fn` writes into viser is safe.
    For widgets built where no `UiCalls` is at hand (the goal gizmos, the goal fields); an
    error propagates to viser, which logs it, as it did from its thread pool."""
    @functools.wraps(fn)
    async def on_loop(event: E) -> None:
        fn(event)
    return on_loop


class UiCalls:
    """Runs calls into viser on the server's event loop (see the module docstring)."""

    def __init__(self, server: viser.ViserServer, errors: list[str] | None = None) -> None:
        self.errors: list[str] = errors if errors is not None else []
        # viser 1.1 keeps its loop privately (the broadcast buffer's, as ViserServer uses it).
        self._loop: asyncio.AbstractEventLoop | None = getattr(server, "_event_loop", None)
        if self._loop is None:
            log.warning("this viser has no _event_loop: calls into it run in the calling thread")
        self._lock = threading.Lock()
        self._latest: dict[str, Callable[[], Any]] = {}

    def on_loop(self) -> bool:
        """Whether the calling thread is running viser's event loop now."""
        try:
            return asyncio.get_running_loop() is self._loop
        except RuntimeError:
            return False

    def call(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run fn(*args) on viser's event loop (now, if this is it)."""
        if self._loop is None or self.on_loop():
            self._run(fn, args)
            return
        with contextlib.suppress(RuntimeError):  # the loop is closed: the server stopped, nobody to show it to
            self._loop.call_soon_threadsafe(self._run, fn, args)

    def wait(self, timeout: float = 5.0) -> bool:
        """Block until every call queued so far has run (a barrier: the queue is FIFO), for a
        caller from Python that must see its writes applied, such as `kuka_lab.Lab` adding a
        controller to the dropdown before it selects it. Returns False if `timeout` seconds
        passed first (a stopped or busy loop); on the loop itself or without one, at once."""
        if self._loop is None or self.on_loop():
            return True
        done = threading.Event()
        try:
            self._loop.call_soon_threadsafe(done.set)
        except RuntimeError:  # the loop is closed: nothing queued will run
            return False
        return done.wait(timeout)

    def latest(self, key: str, fn: Callable[[], Any]) -> None:
        """As `call`, but only the newest pending call for `key` runs (older ones are dropped)."""
        if self._loop is None or self.on_loop():
            self._run(fn, ())
            return
        with self._lock:
            queued = key in self._latest
            self._latest[key] = fn
        if not queued:
            self.call(self._run_latest, key)

    def callback(self, fn: Callable[[E], Any]) -> Callable[[E], Coroutine[Any, Any, None]]:
        """`fn` as a coroutine function, which viser awaits on its event loop (it runs plain
        callbacks on a thread pool): the callback's own writes to widgets are then safe."""
        @functools.wraps(fn)
        async def on_loop(event: E) -> None:
            self._run(fn, (event,))
        return on_loop

    def _run_latest(self, key: str) -> None:
        with self._lock:
            fn = self._latest.pop(key, None)
        if fn is not None:
            self._run(fn, ())

    def _run(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        try:
            fn(*args)
        except Exception:  # a UI update must never take the event loop or the caller down
            self.errors.append(traceback.format_exc(limit=4))
            log.exception("UI call failed")


__all__ = ["UiCalls", "on_event_loop", "viewer_id"]
