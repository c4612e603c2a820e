"""Shared fixtures: the robots loaded once per test session (kinematics only, no visuals)."""

from __future__ import annotations

import pytest

from kuka_core.robot import ROBOTS, example_robot_data_dir, load_robot


@pytest.fixture(scope="session")
def iiwa():
    return load_robot("iiwa14", with_visuals=False)


@pytest.fixture(scope="session")
def course():
    return load_robot("iiwa14-course", with_visuals=False)


@pytest.fixture(scope="session")
def panda():
    """The Franka Panda from example-robot-data; skips where that data is not installed."""
    erd = example_robot_data_dir()
    if erd is None or not (erd / ROBOTS["panda"].urdf).is_file():
        pytest.skip("example-robot-data's panda URDF is not installed")
    return load_robot("panda", with_visuals=False)
