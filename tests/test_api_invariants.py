"""What the API promises beyond the maths (issue 24, item 7): arrays it returns are the
caller's, one retargeter may be shared by threads, a step never returns NaN."""

from __future__ import annotations

import threading
import warnings

import numpy as np
import pytest

from qpretarget import Retargeter
from qpretarget.control import make_controller
from qpretarget.synth import HumanHand, fist
from qpretarget.targets import Targets

CONTROLLERS = ["clik-single", "clik-augmented", "clik-prioritized", "qp-weighted",
               "qp-hierarchy"]


@pytest.mark.parametrize("controller", ["clik-prioritized", "qp-weighted"])
def test_writing_into_a_returned_configuration_changes_no_later_step(shadow_hand,
                                                                     controller) -> None:
    reading = HumanHand().keypoints(fist())
    untouched, written = (Retargeter(shadow_hand, controller=controller) for _ in range(2))
    for retargeter in (untouched, written):
        retargeter.update(reading, 0.0)
    for _ in range(5):
        expected = untouched.step()
        q = written.step()
        np.testing.assert_array_equal(q, expected)
        q[:] = 1e3  # the caller's own array
    np.testing.assert_array_equal(written.q, untouched.q)


@pytest.mark.parametrize("controller", ["clik-prioritized", "qp-weighted"])
def test_threads_sharing_one_retargeter_step_as_one_thread_would(shadow_hand,
                                                                 controller) -> None:
    """Four threads, 50 steps each, on one retargeter: no exception and no failed solve,
    and the 200 steps end where 200 steps of one thread end (steps toward one target
    depend only on how many there were)."""
    reading = HumanHand().keypoints(fist())
    shared, alone = (Retargeter(shadow_hand, controller=controller) for _ in range(2))
    for retargeter in (shared, alone):
        retargeter.update(reading, 0.0)
    errors: list[BaseException] = []

    def steps() -> None:
        try:
            for _ in range(50):
                shared.step()
                shared.tracking_error()
        except BaseException as error:  # noqa: BLE001 (reported by the test)
            errors.append(error)

    threads = [threading.Thread(target=steps) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == []
    for _ in range(200):
        alone.step()
    assert shared.controller.stats.steps == alone.controller.stats.steps == 200
    assert shared.controller.stats.failed_solves == 0
    np.testing.assert_array_equal(shared.q, alone.q)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_targets_far_enough_to_overflow_a_step_hold_the_configuration(shadow_hand,
                                                                      controller) -> None:
    robot = shadow_hand
    steps = make_controller(controller, robot)
    q = robot.initial_q()
    steps.reset(q)
    points = robot.hand_frame_keypoints().copy()
    points[[4, 8]] = 1e308   # finite, and the step's arithmetic overflows
    points[12] = -1e308
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = steps.step(q, Targets(points, None, None), 0.01)
    assert np.all(np.isfinite(out))
    np.testing.assert_array_equal(out, np.clip(q, robot.lower, robot.upper))
    assert steps.stats.skipped_steps == 1


def test_a_copy_of_a_retargeter_has_a_lock_of_its_own(shadow_hand) -> None:
    import copy
    import pickle

    original = Retargeter(shadow_hand)
    for duplicate in (copy.deepcopy(original), pickle.loads(pickle.dumps(original))):
        assert duplicate._lock is not original._lock
        with original._lock:  # held here: the copy must not wait for it
            done = threading.Event()
            threading.Thread(target=lambda d=duplicate, e=done: (d.step(), e.set())).start()
            assert done.wait(10.0)
