"""Which agents publish as each robot id: two at once on one id are a duplicate."""

from fleet.agents_seen import MEMORY_S, PER_ID_MAX, AgentsSeen
from fleet.messages import RobotState


def state(robot_id, session_id, stamp_s):
    return RobotState(
        session_id=session_id, robot_id=robot_id, seq=0, stamp_s=stamp_s, x_m=None, y_m=None,
        theta_rad=None, bias_x_m=None, bias_y_m=None, phase_rad=None, radius_m=None,
        v_m_s=0.0, w_rad_s=0.0, mode="idle", reason="", front_id=None, target_age_s=None,
        link="connected", rejected=0, deadline_misses=0,
    )  # fmt: skip


A, B, C = "000000000000000a", "000000000000000b", "000000000000000c"


def test_two_sessions_at_once_on_one_id_are_a_duplicate_while_both_are_heard():
    seen = AgentsSeen()
    seen.add(state("r1", A, 10.0))
    seen.add(state("r2", B, 10.0))
    assert seen.duplicates(10.0, 0.5) == {} and seen.shared == set()
    seen.add(state("r1", C, 10.2))
    assert seen.duplicates(10.2, 0.5) == {"r1": [A, C]}
    assert seen.duplicates(10.8, 0.5) == {}  # A is no longer heard: r1 is one agent
    seen.add(state("r1", A, 10.9))
    assert seen.duplicates(10.9, 0.5) == {}  # C is silent
    seen.add(state("r1", A, 10.2 + MEMORY_S + 0.1))  # C forgotten (a restarted agent's old)
    assert set(seen.by_id["r1"]) == {A} and seen.shared == set()


def test_memory_is_bounded_by_agents_per_id_and_by_ids():
    seen = AgentsSeen(ids_max=3)
    for k in range(PER_ID_MAX + 5):
        seen.add(state("r1", f"{k:016x}", 1.0))
    assert len(seen.by_id["r1"]) == PER_ID_MAX
    for k in range(10):
        seen.add(state(f"x{k}", A, 1.0))
    assert len(seen.by_id) == 3


def test_a_new_agent_is_seen_once_the_old_ones_are_forgotten_even_at_the_cap():
    seen = AgentsSeen()
    for k in range(PER_ID_MAX):  # forged or restarted sessions, all silent since
        seen.add(state("r1", f"{k:016x}", 1.0))
    seen.add(state("r1", A, 1.0 + MEMORY_S + 0.5))
    assert set(seen.by_id["r1"]) == {A}
