"""The secure profile's access-control policy for the router, generated from the fleet.

Denied by default; subjects are certificate common names (`ground-station certs init`).
Each party is granted actions on keys, in the words of docs/security.md's table:

- `put`: publish on the key;
- `sub`: subscribe to it and receive what is published there;
- `query`: ask its queryables (and hear their replies);
- `serve`: be one of its queryables (receive the queries, reply);
- `token`: hold a liveliness token there;
- `watch`: see the tokens there (liveliness subscriber and query).

Nobody may `delete`. What each party is granted is what its own code does, no more:

- robot r: put its own state and simulation truth, hold its own token; hear the ground
  keys its loop reads (mission, status, commands, target), every robot's state (its
  neighbours, and its own id from another agent: a duplicate), its own pose fixes and the
  lockstep clock; ask for the mission and the status; watch the robots' tokens;
- ground (the ground station, recorder, view, operator commands, and the simulation's
  clock and motion capture, which run under its name): publish the ground keys, the
  clock and every robot's pose fix; hear every key a recording holds; serve and ask the
  mission, the status and mission pushes; hold its own token, watch every token;
- monitor: hear the robots' states, the mission and the status, and ask for the last
  two. It sends nothing anyone acts on: no put, and no query of a `mission_push` (whose
  answer replaces the mission).

Zenoh has no templating, so every robot gets its own rules. Flows are the router's:
`ingress` is what a client sends into the router, `egress` what the router passes on to
it. A declared publisher only sends once the router has told it of a subscriber; that
notice is an egress `declare_subscriber` carrying the listener's pattern as subscribed,
checked against the publisher's rules, so every party that puts may hear of the patterns
others subscribe to its keys by. A rule's key expression must include what is declared
or sent (a subscription wider than the rule gets nothing), so the patterns here are those
of `fleet.keys`.
"""

from __future__ import annotations

from typing import Any

from fleet.keys import FleetKeys

GROUND = "ground"
MONITOR = "monitor"

# Each action as the Zenoh messages that carry it, by the router's flow.
_MESSAGES: dict[str, tuple[tuple[str, str], ...]] = {
    "put": (("ingress", "put"),),
    "sub": (("ingress", "declare_subscriber"), ("egress", "put")),
    "query": (("ingress", "query"), ("egress", "reply")),
    "serve": (("ingress", "declare_queryable"), ("egress", "query"), ("ingress", "reply")),
    "token": (("ingress", "liveliness_token"),),
    "watch": (
        ("ingress", "declare_liveliness_subscriber"), ("ingress", "liveliness_query"),
        ("egress", "liveliness_token"),
    ),
}  # fmt: skip

Grants = dict[str, list[str]]  # action → key expressions


def robot_grants(keys: FleetKeys, robot_id: str) -> Grants:
    own = [keys.robot_state(robot_id), keys.truth(robot_id)]
    return {
        "put": own,
        "sub": [keys.mission, keys.status, keys.roster, keys.cmd, keys.target, keys.robot_states,
                keys.pose_fix(robot_id), keys.clock],
        "query": [keys.mission, keys.status],
        "token": [keys.alive_robot(robot_id)],
        "watch": [keys.alive_robots],
        # the patterns others subscribe to its state and truth by
        "listeners": [*own, keys.robot_states, keys.truths],
    }  # fmt: skip


def ground_grants(keys: FleetKeys) -> Grants:
    published = [keys.target, keys.target_fix, keys.mission, keys.status, keys.roster,
                 keys.cmd, keys.clock, keys.pose_fixes]  # fmt: skip
    asked = [keys.mission, keys.mission_push, keys.status]
    return {
        "put": published,
        "sub": keys.recorded_patterns(),
        "query": asked,
        "serve": asked,
        "token": [keys.alive_ground],
        "watch": [keys.alive_all],
        "listeners": published,
    }


def monitor_grants(keys: FleetKeys) -> Grants:
    return {
        "sub": [keys.robot_states, keys.mission, keys.status],
        "query": [keys.mission, keys.status],
    }


def _rules(party: str, grants: Grants) -> list[dict[str, Any]]:
    """The Zenoh rules granting `grants`: one per (flow, message), its keys in order."""
    by_message: dict[tuple[str, str], list[str]] = {}
    for action, key_exprs in grants.items():
        pairs = (("egress", "declare_subscriber"),) if action == "listeners" else _MESSAGES[action]
        for pair in pairs:
            listed = by_message.setdefault(pair, [])
            listed.extend(k for k in key_exprs if k not in listed)
    rules = []
    for (flow, message), key_exprs in by_message.items():
        rules.append({
            "id": f"{party}-{flow}-{message}", "permission": "allow", "flows": [flow],
            "messages": [message], "key_exprs": key_exprs,
        })  # fmt: skip
    return rules


def access_policy(fleet_id: str, robots: list[str]) -> dict[str, Any]:
    """The router's `access_control` section for this fleet and these robots."""
    keys = FleetKeys(fleet_id)
    parties = [(GROUND, ground_grants(keys)), (MONITOR, monitor_grants(keys))]
    parties += [(robot_id, robot_grants(keys, robot_id)) for robot_id in robots]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for name, grants in parties:
        its_rules = _rules(name, grants)
        rules.extend(its_rules)
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": [r["id"] for r in its_rules], "subjects": [name]})
    return {
        "enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
        "policies": policies,
    }  # fmt: skip
