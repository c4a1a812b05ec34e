"""Which tracked body is the receiver."""

from __future__ import annotations

import numpy as np
import pytest

from handover.k4abt import NUM_JOINTS, Joint
from handover.perception.receiver import ReceiverParams, ReceiverState, select_receiver

P = ReceiverParams()  # lateral 1.0 m, range 3.86 m, margin 0.3 m, switch after 1.0 s


def body(body_id: int, chest) -> tuple[int, np.ndarray]:
    pos = np.full((NUM_JOINTS, 3), 9.0)  # other joints far away: only the chest matters
    pos[Joint.SPINE_CHEST] = chest
    return body_id, pos


def test_no_bodies_gives_none_and_forgets_the_receiver() -> None:
    s = ReceiverState()
    assert select_receiver(s, 0.0, [body(1, (0, 0, 1.5))], P) == 0
    assert select_receiver(s, 0.1, [], P) is None
    assert s.body_id is None and s.challenger_id is None


def test_nearest_candidate_is_chosen() -> None:
    s = ReceiverState()
    bodies = [body(7, (0.0, 0.0, 2.0)), body(3, (0.2, 0.1, 1.5)), body(9, (0.0, 0.0, 3.0))]
    assert select_receiver(s, 0.0, bodies, P) == 1
    assert s.body_id == 3


def test_distance_is_the_full_3d_distance() -> None:
    # (0.9, 0, 1.0) is 1.345 m away, (0, 0, 1.3) is 1.3 m: the second is nearer
    s = ReceiverState()
    assert select_receiver(s, 0.0, [body(1, (0.9, 0.0, 1.0)), body(2, (0.0, 0.0, 1.3))], P) == 1


def test_receiver_kept_while_present_even_if_another_is_slightly_nearer() -> None:
    s = ReceiverState()
    assert select_receiver(s, 0.0, [body(1, (0, 0, 1.5))], P) == 0
    for k in range(50):  # 5 s with someone 0.2 m nearer (under the 0.3 m margin)
        bodies = [body(2, (0.3, 0, 1.3)), body(1, (0, 0, 1.5))]
        assert select_receiver(s, 0.1 * (k + 1), bodies, P) == 1
    assert s.body_id == 1


def test_switch_only_after_margin_held_for_switch_after() -> None:
    s = ReceiverState()
    select_receiver(s, 0.0, [body(1, (0, 0, 2.0))], P)
    bodies = [body(1, (0, 0, 2.0)), body(2, (0, 0, 1.5))]  # 0.5 m nearer > margin
    picks = [select_receiver(s, t, bodies, P) for t in (1.0, 1.5, 1.999, 2.0)]
    assert picks == [0, 0, 0, 1]
    assert s.body_id == 2 and s.challenger_id is None


def test_an_interrupted_challenge_restarts_the_timer() -> None:
    s = ReceiverState()
    select_receiver(s, 0.0, [body(1, (0, 0, 2.0))], P)
    near = [body(1, (0, 0, 2.0)), body(2, (0, 0, 1.5))]
    close = [body(1, (0, 0, 2.0)), body(2, (0, 0, 1.9))]  # within the margin
    assert select_receiver(s, 1.0, near, P) == 0
    assert select_receiver(s, 1.5, close, P) == 0  # challenge dropped
    assert select_receiver(s, 1.6, near, P) == 0
    assert select_receiver(s, 2.5, near, P) == 0  # only 0.9 s since it resumed
    assert select_receiver(s, 2.6, near, P) == 1


def test_receiver_leaving_is_replaced_by_the_nearest_at_once() -> None:
    s = ReceiverState()
    select_receiver(s, 0.0, [body(1, (0, 0, 1.5)), body(2, (0, 0, 2.5))], P)
    assert select_receiver(s, 0.1, [body(2, (0, 0, 2.5)), body(3, (0, 0, 2.0))], P) == 1
    assert s.body_id == 3


@pytest.mark.parametrize(
    ("chest", "inside"),
    [
        ((0.0, 0.0, 1.5), True),
        ((1.0, 0.0, 1.5), True),  # on the lateral limit
        ((-1.01, 0.0, 1.5), False),
        ((1.01, 0.0, 1.5), False),
        ((0.0, 0.0, 3.86), True),  # on the range limit
        ((0.0, 0.0, 3.87), False),
        ((0.0, 0.0, 0.0), False),  # not in front of the sensor
        ((0.0, 0.0, -1.0), False),
        ((0.0, 2.5, 1.5), True),  # vertical offset is not part of the corridor test
    ],
)
def test_bodies_outside_the_corridor_are_ignored(chest, inside: bool) -> None:
    s = ReceiverState()
    assert (select_receiver(s, 0.0, [body(4, chest)], P) == 0) is inside
    # an outside body never wins against an inside one, however near it is
    s = ReceiverState()
    got = select_receiver(s, 0.0, [body(4, chest), body(5, (0.6, 0.0, 3.85))], P)  # 3.90 m
    assert got == (0 if inside else 1)


def test_current_receiver_walking_out_of_the_window_is_dropped() -> None:
    s = ReceiverState()
    select_receiver(s, 0.0, [body(1, (0, 0, 1.5)), body(2, (0, 0, 3.0))], P)
    assert select_receiver(s, 0.1, [body(1, (1.5, 0, 1.5)), body(2, (0, 0, 3.0))], P) == 1
    assert s.body_id == 2


def test_params_change_the_window() -> None:
    p = ReceiverParams(max_lateral_m=0.5, max_range_m=2.0, switch_margin_m=0.0, switch_after_s=0.0)
    s = ReceiverState()
    assert select_receiver(s, 0.0, [body(1, (0.6, 0, 1.5))], p) is None
    assert select_receiver(s, 0.0, [body(1, (0.0, 0, 2.1))], p) is None
    assert select_receiver(s, 0.0, [body(1, (0.0, 0, 1.9))], p) == 0
