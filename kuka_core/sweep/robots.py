"""Robots loaded once per process: a sweep's worker (and the process that plans the study)
parses each URDF once, and every Runner clones its plant from the loaded one."""

from __future__ import annotations

import functools

from ..robot import Robot, load_robot


@functools.cache
def robot(name: str) -> Robot:
    """The robot `name` without visuals, loaded on first use in this process (RobotLoadError if
    it cannot be). The Runner clones it, so a run's switches never leak into the cache."""
    return load_robot(name, with_visuals=False)


__all__ = ["robot"]
