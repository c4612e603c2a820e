"""A thread-safe, coalescing mailbox: many producers (GUI threads), one consumer (the sim thread).

An item posted with a `key` replaces a pending item with the same key and moves to the end
(slider spam collapses to its latest value, in arrival order); an item without a key is
never dropped. `wake` is set on every post, so a sleeping consumer reacts at once.
"""

from __future__ import annotations

import threading
from collections.abc import Hashable
from typing import Generic, TypeVar

T = TypeVar("T")


class Mailbox(Generic[T]):
    """Thread-safe, coalescing queue of `T` (many producers, one consumer)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[Hashable, T] = {}
        self._seq = 0
        self.wake = threading.Event()

    def post(self, item: T, key: str | None = None) -> None:
        """Queue `item`; with a `key`, in place of a pending item with the same key."""
        with self._lock:
            if key is not None:
                self._items.pop(key, None)  # re-insert at the end: keep arrival order
                self._items[key] = item
            else:
                self._seq += 1
                self._items[("seq", self._seq)] = item  # (a tuple never equals a str key)
        self.wake.set()

    def drain(self) -> list[T]:
        """All pending items in arrival order (and the queue emptied)."""
        if not self._items:  # unlocked peek: a miss is caught on the next tick
            return []
        with self._lock:
            items = list(self._items.values())
            self._items.clear()
        return items

    def __len__(self) -> int:
        return len(self._items)
