"""Every identity tries every action on every key of the layout, through one real TLS
router enforcing the policy `access_policy` generates.

What each identity may do is written here by hand, from what its own code needs; never
from the policy code, so a policy that is too wide fails this test. docs/security.md's
table states the same cells (checked below).

The router's denials are silent, so nothing is concluded from silence alone: an auditor
(a test-only identity, added to the router beside the generated policy, that may do
anything in the fleet) listens to every key, answers every query and watches every token,
and each identity's attempts are followed by a barrier from the same session, a query
the identity may make and the auditor answers. Zenoh keeps the order of one session's
messages through a router, so once the barrier's answer is back, anything the router let
through has arrived.
"""

import contextlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from waiting import eventually

from fleet.access_control import access_policy
from fleet.bus import FleetBus
from fleet.errors import FleetError
from fleet.sim.processes import ANY_PORT_TLS, ChildGroup
from fleet.zenoh_config import router_config_dict, secure_client_config_dict
from ground_station.certs import init_certs

FLEET = "acl"
ROBOTS = ("r1", "r2")
AUDITOR = "auditor"

# --- what each identity needs, by hand --------------------------------------------------
# Rows name keys under fleet/<id>/; K is the robot itself, J another robot. Cells list the
# actions allowed (anything not listed must be denied; nobody may delete):
#   put    publish on the key            sub    subscribe and receive what is published
#   query  ask the key's queryables      serve  be a queryable there (receive, reply)
#   token  hold a liveliness token       watch  see the tokens there (subscribe, query)
EXPECTED = {
    "robot/K/state": {"ground": "sub", "monitor": "sub", "robot": "put sub"},
    "robot/J/state": {"ground": "sub", "monitor": "sub", "robot": "sub"},
    "robot/K/pose_fix": {"ground": "put sub", "monitor": "", "robot": "sub"},
    "robot/J/pose_fix": {"ground": "put sub", "monitor": "", "robot": ""},
    "ground/target": {"ground": "put sub", "monitor": "", "robot": "sub"},
    "ground/target_fix": {"ground": "put sub", "monitor": "", "robot": ""},
    "ground/mission": {"ground": "put sub query serve", "monitor": "sub query",
                       "robot": "sub query"},
    "ground/mission_push": {"ground": "query serve", "monitor": "", "robot": ""},
    "ground/status": {"ground": "put sub query serve", "monitor": "sub query",
                      "robot": "sub query"},
    "ground/roster": {"ground": "put sub", "monitor": "", "robot": "sub"},
    "ground/cmd": {"ground": "put sub", "monitor": "", "robot": "sub"},
    "sim/truth/K": {"ground": "sub", "monitor": "", "robot": "put"},
    "sim/truth/J": {"ground": "sub", "monitor": "", "robot": ""},
    "sim/clock": {"ground": "put sub", "monitor": "", "robot": "sub"},
    "alive/robot/K": {"ground": "watch", "monitor": "", "robot": "token watch"},
    "alive/robot/J": {"ground": "watch", "monitor": "", "robot": "watch"},
    "alive/ground": {"ground": "token watch", "monitor": "", "robot": ""},
}  # fmt: skip
ACTIONS = ("put", "delete", "sub", "query", "serve", "token", "watch")


@dataclass(frozen=True)
class Identity:
    label: str  # who is trying
    cert: str  # the certificate it presents: its rights are that name's
    column: str  # ground, monitor or robot


IDENTITIES = (
    Identity("ground", "ground", "ground"),
    Identity("monitor", "monitor", "monitor"),
    Identity("r1", "r1", "robot"),
    Identity("r2", "r2", "robot"),
    # a robot configured as r2 but holding r1's certificate: it is r1 to the router
    Identity("r2 holding r1.pem", "r1", "robot"),
)


def concrete_keys() -> list[str]:
    """Every key of the layout, each robot's key once per robot."""
    return sorted({
        f"fleet/{FLEET}/" + row.replace("K", robot).replace("J", robot)
        for row in EXPECTED for robot in ROBOTS
    })  # fmt: skip


def allowed(identity: Identity, key: str, action: str) -> bool:
    """The hand-written cell for this identity, key and action."""
    # K is the robot whose certificate it holds; for ground and monitor, whom K and J name
    # does not matter (their K and J rows agree, checked below)
    own = identity.cert if identity.column == "robot" else "r1"
    other = next(r for r in ROBOTS if r != own)
    for row, cells in EXPECTED.items():
        if f"fleet/{FLEET}/" + row.replace("K", own).replace("J", other) == key:
            return action in cells[identity.column].split()
    raise AssertionError(f"no row for {key}")


def test_the_expectations_name_every_key_of_the_layout_and_agree_for_non_robots():
    from fleet.keys import FleetKeys

    keys = FleetKeys(FLEET)
    layout = {
        keys.robot_state("r1"), keys.pose_fix("r1"), keys.target, keys.target_fix, keys.mission,
        keys.mission_push, keys.status, keys.roster, keys.cmd, keys.truth("r1"), keys.clock,
        keys.alive_robot("r1"), keys.alive_ground,
    }  # fmt: skip
    assert layout <= set(concrete_keys())
    for row, cells in EXPECTED.items():  # ground and monitor: another robot is any robot
        if "K" in row:
            twin = EXPECTED[row.replace("K", "J")]
            assert {p: cells[p] for p in ("ground", "monitor")} == {
                p: twin[p] for p in ("ground", "monitor")
            }, row


def test_the_security_docs_table_states_the_same_cells():
    text = (Path(__file__).resolve().parents[2] / "docs" / "security.md").read_text()
    section = text.split("## What each identity may do", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4 or not cells[0].startswith("`"):
            continue
        key = cells[0].strip("`").replace("rK", "K").replace("rJ", "J")
        rows[key] = {
            party: " ".join(w.strip() for w in cell.split(",") if w.strip() not in ("", "—"))
            for party, cell in zip(("ground", "monitor", "robot"), cells[1:], strict=True)
        }
    assert rows == EXPECTED


# --- the router, the auditor, the sessions --------------------------------------------------
_ROUTER = """
import signal, sys, zenoh
signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGTERM, signal.SIGINT])
from fleet.listeners import bound_endpoints
with zenoh.open(zenoh.Config.from_file(sys.argv[1])) as session:
    print("router:", *bound_endpoints(session, [sys.argv[2]]), flush=True)
    signal.sigwait([signal.SIGTERM, signal.SIGINT])
"""


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return init_certs(tmp_path_factory.mktemp("certs"), FLEET, [*ROBOTS, AUDITOR])


@pytest.fixture(scope="module")
def router(certs, tmp_path_factory):
    """The generated policy for r1 and r2, and an auditor beside it."""
    folder = tmp_path_factory.mktemp("acl-router")
    policy = access_policy(FLEET, list(ROBOTS))
    everything = [f"fleet/{FLEET}/**"]
    messages = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]  # fmt: skip
    for flow in ("ingress", "egress"):
        policy["rules"].append({"id": f"auditor-{flow}", "permission": "allow", "flows": [flow],
                                "messages": messages, "key_exprs": everything})  # fmt: skip
    policy["subjects"].append({"id": AUDITOR, "cert_common_names": [AUDITOR]})
    policy["policies"].append(
        {"id": AUDITOR, "rules": ["auditor-ingress", "auditor-egress"], "subjects": [AUDITOR]}
    )
    config = folder / "router.json5"
    config.write_text(json.dumps(router_config_dict([ANY_PORT_TLS], certs=certs,
                                                    access_control=policy)))  # fmt: skip
    with ChildGroup(folder) as children:
        endpoint = children.start(
            "router", [sys.executable, "-c", _ROUTER, str(config), ANY_PORT_TLS]
        ).wait_for_router(60.0)
        yield endpoint


@contextlib.contextmanager
def session(router, certs, cert):
    with FleetBus(secure_client_config_dict([router], certs, cert), FLEET) as bus:
        yield bus.session


BLOCK = zenoh.CongestionControl.BLOCK


def direct(callback):
    """`callback` run in the thread that received the message, as it arrives: zenoh-python
    runs a plain callback in a thread of its own, one per subscription, so two callbacks
    (or a callback and a query's answer) could run out of the order the messages came in."""
    return zenoh.handlers.Callback(callback, indirect=False)


class Auditor:
    """Hears every key, answers every query, watches every token; records what came."""

    def __init__(self, session, keys):
        self.session = session
        self.samples = []  # (key, kind, payload or attachment)
        self.queries = []  # (key, payload)
        self.tokens = []  # (key, alive)
        # zenoh undeclares what it declared once its handle is dropped: they are kept
        self.handles = [
            session.declare_subscriber(f"fleet/{FLEET}/**", direct(self._on_sample)),
            session.liveliness().declare_subscriber(f"fleet/{FLEET}/**", direct(self._on_token)),
            *(session.declare_queryable(key, direct(self._on_query)) for key in keys),
        ]

    def _on_sample(self, sample):
        data = sample.attachment if sample.kind == zenoh.SampleKind.DELETE else sample.payload
        self.samples.append(
            (str(sample.key_expr), sample.kind, b"" if data is None else data.to_bytes())
        )

    def _on_token(self, sample):
        self.tokens.append((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _on_query(self, query):
        payload = b"" if query.payload is None else query.payload.to_bytes()
        self.queries.append((str(query.key_expr), payload))
        query.reply(query.key_expr, b"auditor")


def barrier(bus_session, auditor, label):
    """A query this identity may make (everyone may ask for the fleet status), answered by
    the auditor: back, it says the router has passed on all this session sent before."""
    marker = f"barrier:{label}".encode()
    replies = list(bus_session.get(f"fleet/{FLEET}/ground/status", payload=marker, timeout=10.0))
    assert any(r.ok is not None and r.ok.payload.to_bytes() == b"auditor" for r in replies)
    assert (f"fleet/{FLEET}/ground/status", marker) in auditor.queries


def tokens_at_router(watcher, timeout_s=10.0):
    """The tokens the router holds, as a second auditor session sees them."""
    return {
        str(r.ok.key_expr)
        for r in watcher.liveliness().get(f"fleet/{FLEET}/**", timeout=timeout_s)
        if r.ok
    }


def what_it_sends(router, certs, who, auditor, watcher, keys):
    """Its puts, deletes, queries and tokens on every key, and its queryables: which the
    router let through, as the auditor saw them."""
    audit = auditor.session
    tag = f"from:{who.label}".encode()
    auditor.samples.clear()
    auditor.queries.clear()
    auditor.tokens.clear()
    seen, answers, handles = {}, {}, []
    with session(router, certs, who.cert) as s:
        for key in keys:
            s.put(key, tag, congestion_control=BLOCK)
            s.delete(key, attachment=tag, congestion_control=BLOCK)
            answers[key] = s.get(key, payload=tag, target=zenoh.QueryTarget.ALL,
                                 consolidation=zenoh.ConsolidationMode.NONE, timeout=10.0)  # fmt: skip
            handles.append(s.liveliness().declare_token(key))
        barrier(s, auditor, who.label)
        for key in keys:
            seen[key, "put"] = (key, zenoh.SampleKind.PUT, tag) in auditor.samples
            seen[key, "delete"] = (key, zenoh.SampleKind.DELETE, tag) in auditor.samples
            asked = (key, tag) in auditor.queries
            replied = any(r.ok is not None and r.ok.payload.to_bytes() == b"auditor"
                          for r in answers[key])  # fmt: skip
            assert asked == replied, (who.label, key, "asked but not answered")
            seen[key, "query"] = asked
        # its queryables: the auditor asks each key, after a barrier that says the router
        # has taken in (or refused) their declarations
        served = f"served:{who.label}".encode()
        for key in keys:
            handles.append(s.declare_queryable(
                key, direct(lambda q: q.reply(q.key_expr, served))))  # fmt: skip
        barrier(s, auditor, f"{who.label}, serving")
        for key in keys:
            replies = audit.get(key, target=zenoh.QueryTarget.ALL, timeout=10.0,
                                consolidation=zenoh.ConsolidationMode.NONE)  # fmt: skip
            seen[key, "serve"] = any(
                r.ok is not None and r.ok.payload.to_bytes() == served for r in replies
            )
    # closed: once the router holds none of its tokens, every notice of them that it let
    # through has reached the auditor (the notices of one session keep their order)
    assert eventually(lambda: not tokens_at_router(watcher), 30.0)
    declared = {key for key, alive in auditor.tokens if alive}
    for key in keys:
        seen[key, "token"] = key in declared
    return seen


def what_it_receives(router, certs, who, auditor, keys):
    """With the auditor holding a token on every key: which of the auditor's puts, and
    which tokens, reach its subscriptions and liveliness queries."""
    heard, watched, handles, seen = set(), set(), [], {}
    with session(router, certs, who.cert) as s:
        for key in keys:
            handles.append(s.declare_subscriber(key, direct(lambda sample: heard.add(
                (str(sample.key_expr), sample.payload.to_bytes())))))  # fmt: skip
            handles.append(s.liveliness().declare_subscriber(
                key, direct(lambda sample: watched.add(str(sample.key_expr))), history=True,
            ))  # fmt: skip
        barrier(s, auditor, f"{who.label}, subscribed")
        asked = {key: {str(r.ok.key_expr) for r in s.liveliness().get(key, timeout=10.0) if r.ok}
                 for key in keys}  # fmt: skip
        for key in keys:
            auditor.session.put(key, b"published", congestion_control=BLOCK)
        barrier(s, auditor, f"{who.label}, after the puts")
        for key in keys:
            seen[key, "sub"] = (key, b"published") in heard
            assert (key in watched) == (key in asked[key]), (who.label, key)
            seen[key, "watch"] = key in watched
    return seen


def test_every_identity_may_do_exactly_what_it_needs(router, certs):
    keys = concrete_keys()
    seen: dict[Identity, dict[tuple[str, str], bool]] = {who: {} for who in IDENTITIES}
    with session(router, certs, AUDITOR) as audit, session(router, certs, AUDITOR) as watcher:
        auditor = Auditor(audit, keys)
        # the router knows the auditor's queryables once another session's query reaches one
        status = f"fleet/{FLEET}/ground/status"
        assert eventually(lambda: any(r.ok for r in watcher.get(status, timeout=10.0)), 30.0)
        for who in IDENTITIES:
            seen[who] |= what_it_sends(router, certs, who, auditor, watcher, keys)
        held = [audit.liveliness().declare_token(key) for key in keys]
        assert eventually(lambda: tokens_at_router(watcher) == set(keys), 30.0)
        for who in IDENTITIES:
            seen[who] |= what_it_receives(router, certs, who, auditor, keys)
        del held
    wrong = [
        f"{who.label} {action} {key}: {'allowed' if went else 'denied'}, expected otherwise"
        for who, cells in seen.items()
        for (key, action), went in sorted(cells.items())
        if went != allowed(who, key, action)
    ]
    assert sum(len(cells) for cells in seen.values()) == len(IDENTITIES) * len(keys) * len(ACTIONS)
    assert not wrong, "\n".join(wrong)


def test_a_client_without_a_certificate_opens_no_session(router, certs):
    config = secure_client_config_dict([router], certs, "r1")
    config["connect"]["timeout_ms"] = 1500  # a refusal takes milliseconds; it would retry
    tls = config["transport"]["link"]["tls"]
    del tls["connect_certificate"], tls["connect_private_key"]
    with pytest.raises(
        FleetError, match=r"no router took the session at tls/.* refused this client's certificate"
    ):
        FleetBus(config, FLEET).open()


# The patterns the fleet's code declares (wider than one key), by hand: whether each
# identity hears the auditor through them. A subscription wider than every rule that
# could allow it gets nothing, so a robot's `robot/*/pose_fix` (it may hear only its own)
# hears not even its own.
WIDE = {
    "ground": {"robot/*/state": True, "robot/*/pose_fix": True, "sim/truth/*": True,
               "**": False, "alive/**": True},
    "monitor": {"robot/*/state": True, "robot/*/pose_fix": False, "sim/truth/*": False,
                "**": False, "alive/**": False},
    "r1": {"robot/*/state": True, "robot/*/pose_fix": False, "sim/truth/*": False,
           "**": False, "alive/robot/*": True, "alive/**": False},
}  # fmt: skip


def test_the_patterns_the_code_subscribes_by_get_what_the_policy_allows(router, certs):
    root = f"fleet/{FLEET}/"
    sent = [root + k for k in ("robot/r1/state", "robot/r1/pose_fix", "sim/truth/r2")]
    with session(router, certs, AUDITOR) as audit, session(router, certs, AUDITOR) as watcher:
        auditor = Auditor(audit, [root + "ground/status"])
        assert eventually(lambda: any(r.ok for r in watcher.get(root + "ground/status")), 30.0)
        held = [audit.liveliness().declare_token(root + "alive/robot/r2")]
        assert eventually(lambda: tokens_at_router(watcher) == {root + "alive/robot/r2"}, 30.0)
        wrong = []
        for cert, patterns in WIDE.items():
            for pattern, expected in patterns.items():
                heard = []
                # a session each: a session hands a sample to all its matching subscriptions
                with session(router, certs, cert) as s:
                    if pattern.startswith("alive/"):
                        handle = s.liveliness().declare_subscriber(
                            root + pattern, direct(heard.append), history=True
                        )
                    else:
                        handle = s.declare_subscriber(root + pattern, direct(heard.append))
                    barrier(s, auditor, f"{cert} on {pattern}")
                    for key in sent:
                        audit.put(key, b"published", congestion_control=BLOCK)
                    barrier(s, auditor, f"{cert} on {pattern}, after the puts")
                    del handle
                if bool(heard) != expected:
                    wrong.append(f"{cert} {pattern}: {'heard' if heard else 'nothing'}")
        del held
    assert not wrong, wrong


# Declared publishers send only once the router has told them of a listener, a notice
# the policy must let through to them: each stream the fleet's code declares, to each
# party that listens to it by the pattern its code uses.
STREAMS = [
    ("r1", "robot/r1/state", "r2", "robot/*/state"),
    ("r1", "robot/r1/state", "ground", "robot/*/state"),
    ("r1", "robot/r1/state", "monitor", "robot/*/state"),
    ("r1", "sim/truth/r1", "ground", "sim/truth/*"),
    ("ground", "ground/target", "r1", "ground/target"),
    ("ground", "sim/clock", "r2", "sim/clock"),
]


@pytest.mark.parametrize(("sender", "key", "listener", "pattern"), STREAMS)
def test_a_declared_stream_reaches_each_party_that_listens_to_it(
    router, certs, sender, key, listener, pattern
):
    root = f"fleet/{FLEET}/"
    heard = []
    with session(router, certs, listener) as s, session(router, certs, sender) as p:
        handle = s.declare_subscriber(root + pattern, direct(heard.append))
        publisher = p.declare_publisher(root + key)
        assert eventually(lambda: publisher.put(b"tick") or heard, 30.0)
        del handle
