"""Live time-series plots (viser's uPlot): sliding window, decimated, ~10 Hz.

Each chart is a `ChartSpec` (title, which log fields, how to turn a log window into
series); `LivePlots` owns the uPlot handles and refreshes the visible ones from
`SimLoop.window()`. Only finite numbers are sent (the log holds no NaN by construction;
this module checks anyway, so a bad row can never reach the browser).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TypedDict

import numpy as np
import viser
from viser import uplot

# Seven distinguishable joint colours (Tableau 10 subset).
JOINT_COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
                "#7f7f7f", "#bcbd22"]
AXIS_COLORS = ["#d62728", "#2ca02c", "#1f77b4"]



class LineStyle(TypedDict, total=False):
    """How a series is drawn: the `viser.uplot.Series` options the charts use."""

    stroke: str  # CSS colour
    width: float  # [px]
    dash: tuple[float, ...]  # dash and gap lengths [px]


Series = list[tuple[str, np.ndarray, LineStyle]]  # (label, values, style)
ERROR_FLOOR_MM = 1e-3  # the log-scale error chart shows errors down to 1 µm (log 0 is −∞; uPlot labels
# ticks with 3 decimals, so a lower floor would read "0")


@dataclass
class Arm:
    """What the charts need to know about the robot."""

    tau_max: np.ndarray  # effort limits [N·m]
    joint_names: list[str]  # legend labels, one per joint


@dataclass
class ChartSpec:
    """A chart: `build(window, arm)` returns its series (label, y, uPlot style).

    `log_y`: a logarithmic y axis (base 10, auto range) — for errors, which span
    0.001 mm (computed torque) to 100s of mm (impedance without damping); a linear axis
    flattens the small ones onto the zero line."""

    key: str
    title: str
    unit: str
    build: Callable[[dict[str, np.ndarray], Arm], Series]
    default_on: bool = True
    soft_range: tuple[float, float] = (-0.1, 0.1)  # the y axis spans at least this (uPlot soft limits)
    legend: bool = True
    log_y: bool = False


def _joint_pair(actual: str, desired: str) -> Callable[[dict[str, np.ndarray], Arm], Series]:
    """A chart's `build` for a joint-space pair: each joint's `actual` log field solid,
    its `desired` one dashed in the same colour."""
    def build(w: dict[str, np.ndarray], arm: Arm) -> Series:
        n = w[actual].shape[1]
        out: Series = []
        for j in range(n):
            c = JOINT_COLORS[j % len(JOINT_COLORS)]
            out.append((_joint_label(arm, j), w[actual][:, j], {"stroke": c, "width": 1.5}))
        for j in range(n):
            c = JOINT_COLORS[j % len(JOINT_COLORS)]
            out.append((f"{_joint_label(arm, j)} des", w[desired][:, j], {"stroke": c, "width": 1, "dash": (4, 4)}))
        return out
    return build


def _joint_label(arm: Arm, j: int) -> str:
    return arm.joint_names[j] if j < len(arm.joint_names) else f"joint {j + 1}"


def _ee_xyz(w: dict[str, np.ndarray], _arm: Arm) -> Series:
    out: Series = []
    for i, axis in enumerate("xyz"):
        out.append((axis, w["x"][:, i], {"stroke": AXIS_COLORS[i], "width": 1.5}))
    for i, axis in enumerate("xyz"):
        out.append((f"{axis} des", w["x_des"][:, i], {"stroke": AXIS_COLORS[i], "width": 1, "dash": (4, 4)}))
    return out


def _ee_error(w: dict[str, np.ndarray], _arm: Arm) -> Series:
    err_mm = np.maximum(1e3 * np.linalg.norm(w["x_des"] - w["x"], axis=1), ERROR_FLOOR_MM)
    return [("‖x_des − x‖ [mm]", err_mm, {"stroke": "#ff6c0a", "width": 2})]


def _torque(w: dict[str, np.ndarray], arm: Arm) -> Series:
    pct = 100.0 * w["tau"] / arm.tau_max[None, :]
    out: Series = [(_joint_label(arm, j), pct[:, j], {"stroke": JOINT_COLORS[j % len(JOINT_COLORS)], "width": 1.5})
                   for j in range(pct.shape[1])]
    ones = np.ones(pct.shape[0])
    out.append(("+limit", 100.0 * ones, {"stroke": "#c00", "width": 1, "dash": (6, 3)}))
    out.append(("−limit", -100.0 * ones, {"stroke": "#c00", "width": 1, "dash": (6, 3)}))
    return out


CHARTS: list[ChartSpec] = [
    ChartSpec("q", "Joint positions vs desired", "rad", _joint_pair("q", "q_des"), soft_range=(-0.5, 0.5)),
    ChartSpec("error", "End-effector error ‖x_des − x‖", "mm, log scale", _ee_error, log_y=True),
    ChartSpec("dq", "Joint velocities vs desired", "rad/s", _joint_pair("dq", "dq_des"), default_on=False),
    ChartSpec("x", "End-effector xyz vs desired", "m", _ee_xyz, default_on=False, soft_range=(0.0, 1.0)),
    ChartSpec("tau", "Torques (% of limit)", "%", _torque, soft_range=(-100.0, 100.0)),
]


def _finite(y: np.ndarray, decimals: int = 7) -> np.ndarray:
    """Finite values only, rounded: 1e-17 noise must not autoscale a chart into a zoom on
    round-off. (Sent as float64 whatever the input: viser casts uPlot data to its hint.)"""
    y = np.asarray(y, dtype=float)
    return np.round(np.where(np.isfinite(y), y, 0.0), decimals)


class LivePlots:
    """The uPlot charts in a GUI container; `update(window)` refreshes the visible ones."""

    def __init__(self, server: viser.ViserServer, n_joints: int, tau_max: np.ndarray, height: int = 210,
                 joint_names: list[str] | None = None) -> None:
        self.server = server
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.arm = Arm(self.tau_max, list(joint_names or [f"joint {j + 1}" for j in range(n_joints)]))
        self.height = height
        self.handles: dict[str, viser.GuiUplotHandle] = {}
        self.toggles: dict[str, viser.GuiCheckboxHandle] = {}
        empty = {k: np.zeros((2, n_joints)) for k in ("q", "q_des", "dq", "dq_des", "tau")}
        empty.update({k: np.zeros((2, 3)) for k in ("x", "x_des")})
        empty["t"] = np.array([0.0, 1.0])
        with server.gui.add_folder("Show", expand_by_default=False):
            for spec in CHARTS:
                self.toggles[spec.key] = server.gui.add_checkbox(spec.title, spec.default_on)
        for spec in CHARTS:
            series = spec.build(empty, self.arm)
            if spec.log_y:
                y_scale = uplot.Scale(auto=True, distr=3, log=10)
            else:
                # Soft limits (mode 2): a flat line at rest shows as flat, not as an axis
                # zoomed onto nothing.
                y_scale = uplot.Scale(auto=True, range={
                    "min": {"soft": spec.soft_range[0], "mode": 2, "pad": 0.05},
                    "max": {"soft": spec.soft_range[1], "mode": 2, "pad": 0.05}})
            handle = server.gui.add_uplot(
                data=(empty["t"], *[_finite(y) for _, y, _ in series]),
                series=(uplot.Series(label="t [s]"), *[uplot.Series(label=lab, **style) for lab, _, style in series]),
                title=f"{spec.title} [{spec.unit}]",
                scales={"x": uplot.Scale(time=False, auto=True), "y": y_scale},
                # Not live: values under the cursor would make the legend's width jump.
                legend=uplot.Legend(show=spec.legend, live=False),
                # Top padding: uPlot centres a tick label on its tick, so the top one was
                # cut in half at the plotting area's edge.
                padding=(10, 12, 0, 0),
                aspect=2.0, height=height, visible=spec.default_on,
            )
            self.handles[spec.key] = handle
            self._show_with_toggle(handle, self.toggles[spec.key])

    @staticmethod
    def _show_with_toggle(handle: viser.GuiUplotHandle, toggle: viser.GuiCheckboxHandle) -> None:
        """The chart `handle` is visible while its checkbox `toggle` is ticked."""
        def follow(_event: viser.GuiEvent[viser.GuiCheckboxHandle]) -> None:
            handle.visible = toggle.value
        toggle.on_update(follow)

    def update(self, window: dict[str, np.ndarray]) -> int:
        """Push new data to the visible charts; returns how many were updated."""
        if not window or window["t"].size < 2:
            return 0
        t = _finite(window["t"])
        updated = 0
        for spec in CHARTS:
            handle = self.handles[spec.key]
            if not handle.visible:
                continue
            series = spec.build(window, self.arm)
            handle.data = (t, *[_finite(y) for _, y, _ in series])
            updated += 1
        return updated

    def remove(self) -> None:
        for h in self.handles.values():
            h.remove()
        for c in self.toggles.values():
            c.remove()
