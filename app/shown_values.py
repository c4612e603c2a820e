"""Writing a widget's value to show state the simulation already has, without its callbacks.

A viser input's `value` setter runs the widget's `on_update` callbacks (with no client), and
the panel's callbacks post commands: written back after the sim thread changed its settings
(*Continue from here*), the controller dropdown would post a controller event (which resets a
law's state, such as pid's integral) and the switches would record switch events into the
continued run. `show_value` sends the value to every browser and skips the callbacks: what a
redraw is. viser 1.1 keeps the callbacks in the handle's private `_impl.update_cb` list; a
viser without it gets no redraw (and a log line) rather than commands nobody asked for.
"""

from __future__ import annotations

import logging
from typing import Any

log = logging.getLogger("kuka_lab.shown_values")


def show_value(handle: Any, value: Any) -> bool:
    """Set `handle.value = value` (a viser GUI input) without running its update callbacks;
    False (nothing written) when this viser keeps them elsewhere."""
    impl = getattr(handle, "_impl", None)
    callbacks = getattr(impl, "update_cb", None)
    if not isinstance(callbacks, list):
        log.warning("this viser keeps no update_cb list: %r is not redrawn", getattr(handle, "label", handle))
        return False
    impl.update_cb = []  # type: ignore[union-attr]
    try:
        handle.value = value
    finally:
        impl.update_cb = callbacks  # type: ignore[union-attr]
    return True


__all__ = ["show_value"]
