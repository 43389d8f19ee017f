"""The secure profile's access-control policy for the router, generated from the fleet.

Denied by default; subjects are certificate common names (`ground-station certs init`).
Zenoh has no templating, so every robot gets its own rules:

- robot r may publish only its own state, pose fix, simulation truth and liveliness
  token, and subscribe (or query) only what its loop needs: the ground keys, the other
  robots' states and tokens (its neighbours, its ring), its pose fixes, the sim clock;
- the ground station (and the simulation's clock and motion capture, which run under its
  name) may do anything within the fleet;
- a monitor may watch everything and publish nothing.

Flows are the router's: `ingress` is what a client sends into the router, `egress` what
the router passes on to it. A declared publisher only sends once the router has told it
of a subscriber, and that notice is an egress `declare_subscriber` on its own keys.
Subscriptions must match a rule's key expressions exactly (a wider one gets nothing),
so the patterns here are those of `fleet.keys`.
"""

from __future__ import annotations

from typing import Any

from fleet.keys import FleetKeys

GROUND = "ground"
MONITOR = "monitor"
_ALL_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
]  # fmt: skip
_WATCH = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
_HEAR = ["put", "reply", "liveliness_token", "declare_queryable"]


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
        "key_exprs": key_exprs,
    }  # fmt: skip


def access_policy(fleet_id: str, robots: list[str]) -> dict[str, Any]:
    """The router's `access_control` section for this fleet and these robots."""
    keys = FleetKeys(fleet_id)
    everything = [f"{keys.root}/**"]
    ground_keys = [keys.mission, keys.status, keys.cmd, keys.target]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def party(name: str, its_rules: list[dict[str, Any]]) -> None:
        rules.extend(its_rules)
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": [r["id"] for r in its_rules], "subjects": [name]})

    party(GROUND, [
        _rule("ground-in", "ingress", _ALL_MESSAGES, everything),
        _rule("ground-out", "egress", _ALL_MESSAGES, everything),
    ])  # fmt: skip
    party(MONITOR, [
        _rule("monitor-in", "ingress", _WATCH, everything),
        _rule("monitor-out", "egress", _HEAR, everything),
    ])  # fmt: skip
    for robot_id in robots:
        own = [keys.robot_state(robot_id), keys.pose_fix(robot_id), keys.truth(robot_id)]
        heard = [*ground_keys, keys.robot_states, keys.pose_fix(robot_id), keys.clock]
        queried = [keys.mission, keys.status]
        party(robot_id, [
            _rule(f"{robot_id}-pub", "ingress", ["put"], own),
            _rule(f"{robot_id}-token", "ingress", ["liveliness_token"],
                  [keys.alive_robot(robot_id)]),
            _rule(f"{robot_id}-sub", "ingress", ["declare_subscriber"], heard),
            _rule(f"{robot_id}-ask", "ingress", ["query"], queried),
            _rule(f"{robot_id}-hear", "egress", ["put"], heard),
            _rule(f"{robot_id}-answers", "egress", ["reply", "declare_queryable"], queried),
            _rule(f"{robot_id}-watch", "ingress",
                  ["declare_liveliness_subscriber", "liveliness_query"], [keys.alive_robots]),
            _rule(f"{robot_id}-tokens", "egress", ["liveliness_token"], [keys.alive_robots]),
            # so that its declared publishers learn who listens to its own keys: the notice
            # carries the listener's pattern, which must be named as it is subscribed
            _rule(f"{robot_id}-listeners", "egress", ["declare_subscriber"],
                  [*own, keys.robot_states, keys.pose_fixes, keys.truths]),
        ])  # fmt: skip
    return {
        "enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
        "policies": policies,
    }  # fmt: skip
