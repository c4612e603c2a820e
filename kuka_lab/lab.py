"""The dashboard started from Python, with notebook functions as controllers.

    from kuka_lab.lab import Lab
    lab = Lab(robot="iiwa14-course")
    lab.start()                                   # prints the URL (an IFrame in Jupyter)
    def my_pd(t, q, dq, ref, gains):
        return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)
    lab.add_controller(my_pd, gains={"P": 100.0, "D": 2.0})   # in the dropdown, with gain fields
    lab.set_controller(my_pd)                     # run it now; re-run the cell, call again: hot swap
    lab.stop()

A function is recorded as a file is (its source and the globals it reads, `user_function.py`),
so the dashboard's session export embeds it; in this process the function itself runs, with
the notebook's globals, called once per tick and never probed (the margin is not computed for
it unless `probe=True`). `set_controller` with a redefined function swaps it in at the next
tick as a recorded "controller" event, exactly as saving a watched controller file does.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from kuka_core.user_controller import UserCode
from kuka_core.user_function import FunctionSpec, function_code, register_live

from .course import CourseError, _in_jupyter, browser_url, free_port


class Lab:
    """A `Dashboard` (app/server.py) on 127.0.0.1 and a free port, in this process."""

    def __init__(self, robot: str = "iiwa14", port: int | None = None, dt: float | None = 1e-3) -> None:
        """`dt`: the control period [s]. Fixed by default (1 ms, the course's): the automatic
        period probes the controller, which a function is not (None: automatic, for the
        built-ins and files; a function then needs `FunctionSpec(fn, probe=True)`)."""
        from kuka_lab_app.loop import Settings
        from kuka_lab_app.server import Dashboard

        self.dashboard = Dashboard(host="127.0.0.1", port=port or free_port(), robot=robot,
                                   settings=Settings(robot=robot, dt=dt))
        self.functions: dict[str, FunctionSpec] = {}  # by label, the version in use
        self._started = False

    @property
    def url(self) -> str:
        return browser_url(self.dashboard.port, self.dashboard.url)

    def start(self) -> str:
        """Start the simulation and print the URL (an IFrame in Jupyter); returns the URL."""
        if not self._started:
            self.dashboard.start()
            self._started = True
        print(f"kuka-lab dashboard: {self.url}")
        if _in_jupyter():
            from IPython.display import IFrame, display

            display(IFrame(self.url, width="100%", height=720))
        return self.url

    def stop(self) -> None:
        """Stop the simulation and the server (the port is free afterwards)."""
        self.dashboard.stop()
        self._started = False

    def _record(self, fn: Callable[..., Any] | FunctionSpec, gains: dict[str, Any] | None) -> UserCode:
        spec = fn if isinstance(fn, FunctionSpec) else FunctionSpec(fn, dict(gains or {}))
        if not callable(spec.fn):
            raise CourseError(f"a controller must be a function (t, q, dq) or (t, q, dq, ref, gains), got "
                              f"{type(spec.fn).__name__}")
        code, _source = function_code(spec)
        old = self.functions.get(code.label)
        if old is not None and gains is None and not isinstance(fn, FunctionSpec):
            # A redefined function keeps what add_controller declared with it (gains, space, …).
            spec = FunctionSpec(spec.fn, old.gains, old.space, old.gravity_comp, old.clock, old.probe)
            code, _source = function_code(spec)
        # Checked now (arity, gains), as a file is when it is loaded: a sentence, nothing changed.
        from kuka_core.user_function import LoadedFunction

        LoadedFunction(code, spec)
        register_live(code, spec)
        self.functions[code.label] = spec
        return code

    def add_controller(self, fn: Callable[..., Any] | FunctionSpec, gains: dict[str, Any] | None = None) -> str:
        """Put `fn` in the controller dropdown (label `NAME.py:NAME`) with fields for its
        `gains` (defaults); returns the label. Adding a redefined function replaces it: if it
        is the one running, it takes over at the next tick."""
        code = self._record(fn, gains)
        d = self.dashboard
        d.add_user_code(code, list(self.functions[code.label].gains))  # the file-reload path
        d.ui.wait()  # the dropdown has the label when this returns (the panel writes on viser's loop)
        return code.label

    def set_controller(self, fn: Callable[..., Any] | FunctionSpec, gains: dict[str, Any] | None = None) -> str:
        """Run `fn` from the next tick (adding it first if needed): the hot swap of a
        notebook's re-run cell. Returns its label."""
        label = self.add_controller(fn, gains)
        if self.dashboard.loop.runner.controller.name != label:
            self.dashboard.loop.post("controller", {"name": label})
            self.dashboard.ui.call(setattr, self.dashboard.panel.controller, "value", label)
            self.dashboard.ui.wait()
        return label


__all__ = ["Lab"]
