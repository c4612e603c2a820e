"""The status line at the top of the panel: five fixed rows from the sim loop's `Status`."""

from __future__ import annotations

import re

from kuka_core.stability import GROWTH_UNSTABLE

from .status import Status

STATUS_ROWS = 5  # fixed: a longer state never wraps and moves the tabs below


def status_html(st: Status | None, viewers: int = 1) -> str:
    """The status block's HTML (`data-testid='kuka-status'`), each row cut with an ellipsis
    and its full text in a tooltip."""
    return rows_html(["starting…"] if st is None else status_rows(st, viewers))


def rows_html(rows: list[str]) -> str:
    """The status block of `rows` (HTML, at most STATUS_ROWS shown; the replay's too)."""
    rows = rows + [""] * (STATUS_ROWS - len(rows))
    cells = "".join(
        f"<div title='{strip_tags(r)}' style='white-space:nowrap;overflow:hidden;text-overflow:ellipsis;"
        f"height:1.5em'>{r or '&nbsp;'}</div>" for r in rows[:STATUS_ROWS])
    return ("<div data-testid='kuka-status' style='font-family:ui-monospace,monospace;font-size:12px;"
            f"line-height:1.5;padding:4px 2px;box-sizing:content-box;height:{1.5 * STATUS_ROWS}em;"
            # (content-box: the rows' height plus the padding; viser's CSS makes boxes border-box,
            # which cut the fifth row; the margin keeps it clear of the tab bar below)
            "margin-bottom:10px;overflow:hidden;color:#2b2d31'>"
            + cells + "</div>")


def run_state(st: Status) -> str:
    """What the run is doing, in a few words ("DIVERGED", "running task (…)", "holding")."""
    if st.diverged is not None and st.stopped_by == "user_code":
        return "paused: your controller failed"
    if st.diverged:
        return "DIVERGED"
    if st.paused:
        return "paused"
    if st.task_running and st.task_end is not None and st.t < st.task_end:
        return f"running task (last goal due at {st.task_end:g} s)"
    if st.task_running:
        return "task done, holding the last goal"
    return "holding"


def status_rows(st: Status, viewers: int) -> list[str]:
    m = st.margin
    color = "#1a7f37" if m < 1.0 else ("#a66f00" if m < 1.6 else "#c00000")
    speed = "max" if st.speed < 0 else f"{st.speed:g}×"
    flags = []
    if st.saturated:
        flags.append("<span style='color:#c00000'>torque saturated</span>")
    if st.at_limit:
        flags.append("<span style='color:#c00000'>joint limit</span>")
    rows = [
        f"<b>t</b> {st.t:7.3f} s &nbsp; <b>RTF</b> {st.rtf:4.2f} ({speed}) &nbsp; <b>{run_state(st)}</b>",
        (f"<b>{st.controller}</b> @ {1.0 / st.dt:,.0f} Hz (dt {st.dt * 1e3:g} ms) on {st.robot}"
         f" · {st.engine} engine"),
        # The number first: the panel is narrow, and the end of a row is what gets cut.
        (f"<b>stability margin</b> <span style='color:{color};font-weight:bold'>{m:.2f}</span>"
         f" (unstable ≥ 2) = dt·λmax(M⁻¹(D+dt·K/2))" if m >= 0 else
         "<b>stability margin</b> not probed (your code is called once per tick only; tick "
         "<i>Probe my controller's margin</i> in Code, then Reset)")
        + ("" if st.growth_rate is None else
           f" · <b>growth</b> <span style='color:{'#c00000' if st.growth_rate > GROWTH_UNSTABLE else '#1a7f37'};"
           f"font-weight:bold'>{st.growth_rate:.3g}/s</span> (law state; grows &gt; {GROWTH_UNSTABLE:g})"),
        f"<b>viewers</b> {viewers} · {st.model}" + (" · " + " · ".join(flags) if flags else ""),
    ]
    if st.diverged is not None and st.stopped_by == "user_code":  # nothing is lost: the failing tick did nothing
        rows.append(f"<span style='color:#c00000'>Paused at t = {st.diverged_at:.3f} s: {st.diverged}. "
                    "Save a fixed file to go on, or Reset.</span>")
    elif st.diverged:
        rows.append(f"<span style='color:#c00000'>Stopped at t = {st.diverged_at:.3f} s: {st.diverged}. "
                    "Reset to start again.</span>")
    return rows


def strip_tags(html: str) -> str:
    """The row's text for its tooltip (the full text of a row cut by the ellipsis)."""
    return re.sub(r"<[^>]+>", "", html).replace("&nbsp;", " ").replace("'", "’")


__all__ = ["STATUS_ROWS", "rows_html", "run_state", "status_html", "status_rows", "strip_tags"]
