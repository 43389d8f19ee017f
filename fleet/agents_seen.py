"""Which agents publish as each robot id: one robot id, one robot, or a duplicate.

Every message carries its sender's session id, drawn when the process starts. Two
sessions heard at once on one robot's state key are two agents with one id (a copied
config started twice, two robots that found the id free at the same instant): two real
robots. The agents, the ground station, the monitor and the view keep this alike. No I/O.
"""

from __future__ import annotations

from fleet.messages import RobotState

# Each agent's newest state is kept this long after the newest of its id (a restarted
# agent's old session is forgotten then), and at most this many agents per id.
MEMORY_S = 5.0
PER_ID_MAX = 8


class AgentsSeen:
    """The newest state of each agent (session) publishing as each robot id."""

    def __init__(self, ids_max: int = 1000) -> None:
        self.by_id: dict[str, dict[str, RobotState]] = {}
        self.shared: set[str] = set()  # ids heard from two or more agents within MEMORY_S
        self._ids_max = ids_max  # a flood of made-up ids cannot grow memory

    def add(self, state: RobotState) -> None:
        by_session = self.by_id.get(state.robot_id)
        if by_session is None:
            if len(self.by_id) >= self._ids_max:
                return
            by_session = self.by_id[state.robot_id] = {}
        if len(by_session) > 1 or state.session_id not in by_session:
            for session_id, old in list(by_session.items()):
                if state.stamp_s - old.stamp_s > MEMORY_S:
                    del by_session[session_id]  # forgotten first: room for a new one
        if state.session_id not in by_session and len(by_session) >= PER_ID_MAX:
            return
        by_session[state.session_id] = state
        if len(by_session) > 1:
            self.shared.add(state.robot_id)
        else:
            self.shared.discard(state.robot_id)

    def duplicates(self, now_s: float, window_s: float) -> dict[str, list[str]]:
        """Robot id → the session ids of its agents, for each id that two or more agents
        have published as within `window_s` of `now_s`."""
        found = {}
        for robot_id in self.shared:
            sessions = sorted(
                session_id for session_id, state in self.by_id[robot_id].items()
                if abs(now_s - state.stamp_s) <= window_s
            )  # fmt: skip
            if len(sessions) > 1:
                found[robot_id] = sessions
        return found
