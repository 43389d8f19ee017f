"""Replays and stale stamps are told apart from new messages and restarted senders."""

import pytest

from fleet.freshness import Freshness
from fleet.messages import Command, PoseFix, TargetState

SENDER = "00000000000000a1"
RESTARTED = "00000000000000a2"


def target(seq, stamp_s=100.0, session=SENDER):
    return TargetState(
        session_id=session, seq=seq, stamp_s=stamp_s, x_m=0.0, y_m=0.0, vx_m_s=0.0,
        vy_m_s=0.0, source="model",
    )  # fmt: skip


def command(seq, action, stamp_s=100.0, session=SENDER):
    return Command(session_id=session, seq=seq, stamp_s=stamp_s, action=action)


@pytest.fixture
def now():
    return [100.0]


@pytest.fixture
def fresh(now):
    return Freshness(5.0, lambda: now[0])


def test_newer_seq_passes_and_a_repeat_or_an_older_one_is_a_replay(fresh):
    assert fresh.check("k", target(3)) is None
    assert fresh.check("k", target(4)) is None
    assert fresh.check("k", target(4)) == "replay"
    assert fresh.check("k", target(2)) == "replay"
    assert fresh.check("k", target(5)) is None


def test_a_restarted_sender_starts_again_from_any_seq(fresh):
    assert fresh.check("k", target(50)) is None
    assert fresh.check("k", target(0, session=RESTARTED)) is None
    assert fresh.check("k", target(1, session=RESTARTED)) is None
    assert fresh.check("k", target(1, session=RESTARTED)) == "replay"


def test_two_senders_on_one_key_are_each_held_to_their_own_order(fresh):
    assert fresh.check("cmd", command(3, "stop")) is None
    assert fresh.check("cmd", command(0, "start", session=RESTARTED)) is None
    assert fresh.check("cmd", command(2, "start")) == "replay"  # the first sender's old one
    assert fresh.check("cmd", command(4, "start")) is None


def test_keys_are_independent(fresh):
    assert fresh.check("a", target(7)) is None
    assert fresh.check("b", target(7)) is None


def test_a_stamp_outside_the_window_is_stale_either_way(fresh, now):
    assert fresh.check("k", target(1, stamp_s=94.9)) == "stale"
    assert fresh.check("k", target(2, stamp_s=105.1)) == "stale"
    assert fresh.check("k", target(3, stamp_s=95.0)) is None
    now[0] = 200.0
    assert fresh.check("k", target(4, stamp_s=100.0)) == "stale"
    fix = PoseFix(stamp_s=100.0, x_m=0.0, y_m=0.0, theta_rad=0.0, std_xy_m=0.01,
                  std_theta_rad=0.01)  # fmt: skip
    assert fresh.check("f", fix) == "stale"  # no seq, still stamped


def test_a_stale_message_is_not_remembered(fresh):
    assert fresh.check("k", target(9, stamp_s=0.0)) == "stale"
    assert fresh.check("k", target(1)) is None


def test_an_estop_is_never_dropped_for_its_seq_or_stamp(fresh):
    assert fresh.check("cmd", command(5, "stop")) is None
    assert fresh.check("cmd", command(5, "start")) == "replay"
    assert fresh.check("cmd", command(1, "estop")) is None
    assert fresh.check("cmd", command(1, "estop")) is None
    assert fresh.check("cmd", command(2, "estop", stamp_s=0.0)) is None  # 100 s old
    assert fresh.check("cmd", command(6, "start", stamp_s=0.0)) == "stale"


def test_without_a_window_only_the_order_counts():
    fresh = Freshness(None, lambda: 0.0)
    assert fresh.check("k", target(1, stamp_s=1e9)) is None
    assert fresh.check("k", target(1, stamp_s=1e9)) == "replay"


def test_memory_is_bounded_by_the_keys_remembered(now):
    fresh = Freshness(5.0, lambda: now[0], keys_max=100)
    for k in range(10_000):
        assert fresh.check(f"fleet/x/robot/r{k}/state", target(0)) is None
    assert len(fresh._newest) == 100


def test_a_window_must_be_positive():
    with pytest.raises(ValueError, match="positive"):
        Freshness(0.0, lambda: 0.0)
