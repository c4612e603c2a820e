"""Recorded runs in the dashboard: open one, scrub it, pin runs as references beside another.

Everything here reads logs and never runs code: a run is opened from its files
(`kuka_core.runs.open_run`), its motion, goals, pushes and events come from its log and its
scenario's events (`kuka_core.timeline`). One concept per module:

    clock.py       the replay clock: time ↔ log row, play / pause, speed, frame steps (no viser)
    moment.py      what a recorded run shows at a time: q, x, x_des, goals, push, trail, margin (no viser)
    event_list.py  a run's events as rows of (time, kind, values) (no viser)
    compare.py     the references (≤ 3), their metrics table and their traces beside a run's (no viser)
    upload.py      the upload's size cap (refused when the transfer starts) and bytes → an opened run
    ghost.py       a translucent second arm that follows a reference
    plots.py       the charts in replay and compare: the whole run, a cursor, dashed references
    runs_tab.py    the panel's Runs tab (open, timeline, events, pin, table, back to live)
    replay.py      `Replay`: the dashboard's replay mode, wiring the above to the scene and the loop
    sweep_view.py  a sweep's results folder (`serve --open DIR`): its heatmap, a cell's gains loaded live
"""
