"""Shared fixtures: the robots loaded once per test session (kinematics only, no visuals),
and a running dashboard sim loop (`loop`, with its notifications in `events`)."""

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


@pytest.fixture
def events() -> list[tuple[str, str]]:
    """The (level, message) notifications the `loop` fixture's sim thread sends."""
    return []


@pytest.fixture
def loop(events):
    """A running loop holding home; the test asserts the thread is still healthy at the end."""
    import time

    from kuka_lab_app.loop import SimLoop  # (imported here: most tests need no dashboard)

    lp = SimLoop(on_event=lambda level, message: events.append((level, message)))
    lp.start()
    end = time.perf_counter() + 5.0
    while lp.status().ticks == 0:
        assert time.perf_counter() < end, "timed out after 5 s waiting for the first tick"
        time.sleep(0.002)
    yield lp
    alive = lp.alive
    lp.stop()
    assert alive, "the sim thread died"
    assert not lp.errors, "internal errors in the sim thread:\n" + "\n".join(lp.errors)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """The random order's seed, also under -q (pytest-randomly puts it only in the header)."""
    seed = getattr(config.option, "randomly_seed", None)
    if seed is not None and getattr(config.option, "randomly_reorganize", True):
        terminalreporter.write_line(f"tests ran in random order: rerun this order with -p randomly --randomly-seed={seed} "
                                    "(file order: -p no:randomly)")
