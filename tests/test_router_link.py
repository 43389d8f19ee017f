"""The link to the router as an operator reads it: lost and back, with times."""

from fleet.router_link import RouterLink, utc


def test_a_lost_router_is_said_with_its_time_and_its_return_with_how_long():
    now = [100.0]
    said = []
    link = RouterLink("tcp/127.0.0.1:7447", said.append, clock=lambda: now[0])
    assert link.note() is None
    link.changed(True)  # already linked: nothing to say
    link.changed(False)
    now[0] = 103.9
    assert link.note() == "no router at tcp/127.0.0.1:7447: last heard 3.9 s ago"
    link.changed(False)  # said once
    link.changed(True)
    assert said == [
        f"router lost at {utc(100.0)} (tcp/127.0.0.1:7447)",
        f"router back at {utc(103.9)}, 3.9 s after it was lost",
    ]
    assert link.note() is None and utc(0.25) == "00:00:00.250 UTC"
