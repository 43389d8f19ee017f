"""Which robots share an agent host in a distributed run (`agent_groups`)."""

from fleet.sim.distributed import agent_groups

RING = [f"r{k}" for k in range(1, 8)]


def _here(robot_id):
    return ("a", None)


def test_robots_of_a_place_share_hosts_in_ring_order_at_most_n_to_a_process():
    assert agent_groups(RING, 3, (), False, _here) == [
        ["r1", "r2", "r3"],
        ["r4", "r5", "r6"],
        ["r7"],
    ]


def test_one_to_a_process_means_no_host():
    assert agent_groups(RING, 1, (), False, _here) == []


def test_a_robot_the_runner_signals_runs_alone_and_the_others_close_up():
    assert agent_groups(RING, 3, {"r2", "r5"}, False, _here) == [["r1", "r3", "r4"], ["r6", "r7"]]


def test_robots_on_emulated_links_each_run_alone():
    # each link is a namespace of its own, and its agent is wrapped into it
    assert agent_groups(RING, 4, (), True, _here) == []


def test_a_host_never_spans_two_places():
    # robot k on host k mod 2, hosts in two cells: a process stays on one host
    def place(robot_id):
        k = RING.index(robot_id)
        return ("ab"[k % 2], f"host{k % 2}")

    groups = agent_groups(RING, 10, (), False, place)
    assert groups == [["r1", "r3", "r5", "r7"], ["r2", "r4", "r6"]]
    assert all(len({place(r) for r in group}) == 1 for group in groups)
