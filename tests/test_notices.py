"""The dashboard's notifications: one card per message in a tab, and one export per tab at a time."""

from __future__ import annotations

import threading

from test_gain_path import free_port
from test_loop import wait_until


class Card:
    def __init__(self) -> None:
        self.removed = False

    def remove(self) -> None:
        self.removed = True


class Tab:
    """A stand-in for viser's ClientHandle: records the cards it was given."""

    def __init__(self, client_id: int) -> None:
        self.client_id = client_id
        self.cards: list[tuple[str, str, Card]] = []

    def add_notification(self, title: str, body: str, **_: object) -> Card:
        card = Card()
        self.cards.append((title, body, card))
        return card


def test_the_same_message_again_replaces_its_card_and_another_message_adds_one():
    from kuka_lab_app.notices import Notices

    notices = Notices(server=None, ui=None, running_controller=lambda: "pd")  # type: ignore[arg-type]
    tab, other = Tab(1), Tab(2)
    for _ in range(10):  # "Run task" pressed ten times on gains that stop the run at once
        notices._to_one(tab, "error", "Stopped: torques chattering")
    up = [c for c in tab.cards if not c[2].removed]
    assert len(tab.cards) == 10 and len(up) == 1  # one card up, the newest
    notices._to_one(tab, "error", "another sentence")
    notices._to_one(other, "error", "Stopped: torques chattering")  # another tab gets its own
    assert sum(not c[2].removed for c in tab.cards) == 2 and len(other.cards) == 1


def test_a_tab_pressing_export_again_while_its_export_builds_gets_one_file():
    from kuka_lab_app import export_job
    from kuka_lab_app.server import Dashboard

    dash = Dashboard(host="127.0.0.1", port=free_port())
    dash.start()
    release = threading.Event()
    real = export_job._build_and_send
    export_job._build_and_send = lambda *a: (release.wait(30), real(*a))  # type: ignore[assignment]
    try:
        first = export_job.start_export(dash, None)
        again = export_job.start_export(dash, None)
        assert first is not None and again is None  # the second press is told, not queued
        release.set()
        first.join(60)
        assert not first.is_alive()
        third = export_job.start_export(dash, None)  # done: the tab may export again
        assert third is not None
        third.join(60)
        wait_until(lambda: "left before the export" in dash.panel.export_status.content, timeout=30,
                   what="the export's end (no tab asked)")
    finally:
        export_job._build_and_send = real  # type: ignore[assignment]
        release.set()
        dash.stop()
