"""The planner answers guidance on one thread while another folds scans in and
re-solves (`planner.service` without lockstep): guidance never waits for a
re-solve in progress, and advances a goal only under the refresh lock."""

from __future__ import annotations

import threading

import numpy as np

from planner.mission import AvoidancePlanner
from planner.safety import SafetyEvent

GOAL = np.array([0.0, -2000.0, 150.0])
JOIN_S = 30.0  # bounded: a guidance that waited for the held lock would not return before the test releases it


def _planner() -> AvoidancePlanner:
    planner = AvoidancePlanner([GOAL])
    planner.guidance(0.0, [0.0, 0.0, 180.0])  # a first field
    return planner


def _guidance_in_thread(planner: AvoidancePlanner, position: list[float]) -> tuple[threading.Thread, list]:
    out: list = []
    thread = threading.Thread(target=lambda: out.append(planner.guidance(1.0, position, refresh=False)), daemon=True)
    thread.start()
    return thread, out


def test_guidance_is_answered_from_the_last_field_while_a_refresh_holds_the_map():
    planner = _planner()
    with planner.refresh_lock:  # a re-solve in progress on the map thread
        thread, out = _guidance_in_thread(planner, [0.0, -20.0, 180.0])
        thread.join(JOIN_S)
        assert not thread.is_alive() and len(out) == 1
    assert np.isfinite(out[0].heading_rad) and out[0].goal_index == 0


def test_reaching_a_goal_waits_for_the_refresh_in_progress_and_advances_once():
    planner = AvoidancePlanner([GOAL, GOAL + np.array([0.0, -1000.0, 0.0])])
    planner.guidance(0.0, [0.0, 0.0, 180.0])
    at_goal = (GOAL + np.array([0.0, 10.0, 0.0])).tolist()
    with planner.refresh_lock:
        thread, out = _guidance_in_thread(planner, at_goal)
        thread.join(0.5)  # a condition, not a timing: it cannot finish while the lock is held
        assert thread.is_alive() and planner.goal_index == 0
    thread.join(JOIN_S)
    assert not thread.is_alive() and out[0].goal_index == 1
    planner.refresh(at_goal)  # the map thread's refresh at the same position advances nothing more
    assert planner.goal_index == 1


def test_field_events_raised_on_the_map_thread_are_all_popped_on_the_guidance_thread():
    planner = _planner()

    writer = threading.Thread(target=lambda: [planner.events.append(SafetyEvent("field_adapted", "", str(i), "warning"))
                                              for i in range(2000)])
    popped: list = []
    writer.start()
    while writer.is_alive():
        popped.extend(planner.pop_events())
    writer.join(JOIN_S)
    popped.extend(planner.pop_events())
    assert [e.detail for e in popped] == [str(i) for i in range(2000)]
