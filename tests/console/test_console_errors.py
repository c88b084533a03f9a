"""A user's mistake on the Run page is shown in the page's own words.

Library errors name their parameters (``source="faults"``, `` `allow_late_faults` ``); the
command line turns those into its options, the console into the names on its page.
"""

from __future__ import annotations

import pytest
from consolerun import finish

from tumourmimic.console.worker import LiveRun, RunRequest, message_for_the_page
from tumourmimic.errors import TumourMimicError
from tumourmimic.twin.faults import FaultSpecError

pytest.importorskip("nicegui")


def test_parameters_are_named_as_the_page_names_them():
    err = FaultSpecError("valve-stuck: t = 99 s is after the end of the run; give an "
                         "earlier time, more `trials`, or `allow_late_faults` if you mean it",
                         source="faults")
    msg = message_for_the_page(err)
    assert "`" not in msg
    assert msg.startswith("'inject a fault' / 'fault at t': valve-stuck")
    assert "more 'trials'" in msg and "'tumourmimic run --allow-late-faults'" in msg
    # a parameter the page has no name for is left as plain text
    assert message_for_the_page(TumourMimicError("see `lead_s`", source="x")) == "x: see lead_s"


def test_a_fault_after_the_end_of_the_run_is_refused_in_the_pages_words(tmp_path):
    live = LiveRun()
    live.start(RunRequest(source="sin", motion_opts={"period": "2"}, trials=1,
                          faults=("valve-stuck:1A@99",), out_dir=str(tmp_path / "late")))
    s = finish(live)
    assert s["status"] != "finished"
    assert "`" not in s["error"] and "more 'trials'" in s["error"], s["error"]
    assert "valve-stuck" in s["error"] and "99" in s["error"]
    assert not (tmp_path / "late").exists()  # a refused run writes nothing
