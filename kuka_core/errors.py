"""One root for every error kuka-lab raises on purpose (mink's `exceptions.py` pattern).

`except kuka_core.KukaLabError` catches them all; each area's error also derives from the
built-in exception it always was (ValueError, OSError), so existing handlers keep working.
Every message is one sentence a user can act on.
"""

from __future__ import annotations


class KukaLabError(Exception):
    """Base of every kuka-lab error."""


__all__ = ["KukaLabError"]
