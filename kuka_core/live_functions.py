"""The live functions of this process: recorded sources whose controller is a Python object.

A function passed from Python (`user_function.py`) is recorded in a scenario as the source
of a module (`UserCode`), but in the process that passed it the function itself runs, with
its own globals. `make_user_controller` asks here first, by the source's SHA-256; this
module imports nothing of kuka-lab, so the file path and the function path do not import
each other.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Factory = Callable[[Any, Any, "dict[str, Any] | None"], Any]  # (robot, code, gains) -> Controller

_FACTORIES: dict[str, Factory] = {}


def register(sha256: str, factory: Factory) -> None:
    """Controllers made from the source with this hash are `factory(robot, code, gains)`."""
    _FACTORIES[sha256] = factory


def unregister(sha256: str) -> None:
    _FACTORIES.pop(sha256, None)


def lookup(sha256: str) -> Factory | None:
    return _FACTORIES.get(sha256)


__all__ = ["Factory", "lookup", "register", "unregister"]
