"""The sweep's one error type: a study that cannot run, said in one sentence."""

from __future__ import annotations

from ..errors import KukaLabError


class SweepError(KukaLabError, ValueError):
    """A study (flags, a study file, a results folder, a backend) that cannot run; one sentence."""


__all__ = ["SweepError"]
