"""`show_value` redraws a widget without its callbacks (a redraw posts no command), and the
*Control period* labels a continued recording's period."""

from __future__ import annotations

import pytest
import viser
from kuka_lab_app.panel import DT_CHOICES, dt_label
from kuka_lab_app.shown_values import show_value


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def test_show_value_sets_the_value_and_runs_no_callback_while_a_plain_write_does(server):
    box = server.gui.add_checkbox("switch", False)
    dropdown = server.gui.add_dropdown("controller", ("pd", "impedance"), initial_value="pd")
    calls: list[str] = []
    box.on_update(lambda e: calls.append("box"))
    dropdown.on_update(lambda e: calls.append("dropdown"))
    assert show_value(box, True) and show_value(dropdown, "impedance")
    assert (box.value, dropdown.value, calls) == (True, "impedance", [])
    box.value = False  # a write from Python runs the callbacks (what show_value avoids)
    assert calls == ["box"]
    assert show_value(box, True) and calls == ["box"]  # and the callback is still wired afterwards
    box.value = False
    assert calls == ["box", "box"]


def test_dt_label_is_the_choice_for_its_period_or_one_of_the_same_form():
    assert dt_label(None) == "auto (stable)"
    assert dt_label(5e-4) == "0.5 ms (2 kHz)" and DT_CHOICES[dt_label(5e-4)] == 5e-4
    assert dt_label(0.0005000000000000001) == "0.5 ms (2 kHz)"  # (a period read back from a file)
    assert dt_label(2e-3) == "2 ms (500 Hz)"
