"""The link emulator, for real: robot and ground in namespaces of their own, joined by TUN
devices and the userspace forwarder that applies the link model to every packet. What it
delivers is measured with UDP probes (`fleet.sim.link_selftest`), the kernel's TCP is
carried through it, cuts, heals and scripted events take effect, and nothing of a run is
left behind, also when the emulator is killed.

That needs root, which CI is: as root an emulated link that cannot be made fails the
test; elsewhere it is skipped, saying why. The spec's checks and the self-test's
arithmetic need nothing and always run.
"""

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest
from waiting import eventually

from fleet import defaults
from fleet.errors import FleetError
from fleet.sim import netns
from fleet.sim.link_emulator import EVENT, LinkEmulator, spec_of, write_spec
from fleet.sim.link_hosts import LinkHosts, missing
from fleet.sim.link_model import PROFILES, LinkProfile
from fleet.sim.link_selftest import direction_figures, profile_table, run_selftest

PORT = 47_700

# A busy WLAN without its stalls: 20 ms ± 5 ms, 10 % of packets lost in bursts of 3.
BUSY_NO_STALLS = LinkProfile(
    "busy-no-stalls", delay_s=0.020, jitter_s=0.005, loss_rate=0.10, burst_packets=3,
    rate_bit_s=5e6,
)  # fmt: skip


@pytest.fixture
def need_links():
    why_not = missing()
    if why_not is not None:
        if os.geteuid() == 0:
            pytest.fail(f"{why_not}: as root (as in CI) the link emulator must be tested")
        pytest.skip(f"{why_not}: the link emulator needs namespaces and TUN devices (CI is root)")


def leftovers(hosts: LinkHosts) -> list[str]:
    """What of `hosts` and its emulator is still there: namespaces, and TUN devices here
    or in them."""
    names = set(hosts.namespace_names())
    slots = [hosts.robot(r).slot for r in hosts.robot_ids]
    devices = {f"{prefix}{slot}" for slot in slots for prefix in ("zfu", "zfd")}
    left = [ns for ns in netns.namespaces() if ns in names]
    for where in [None, *left]:
        argv = ["ip", *([] if where is None else ["-n", where]), "-o", "link"]
        listed = subprocess.run(argv, capture_output=True, text=True).stdout
        links = {line.split(":")[1].strip().split("@")[0] for line in listed.splitlines()}
        left += [f"{where or 'here'}:{dev}" for dev in sorted(links & devices)]
    return left


def start_emulator(hosts, tmp_path, up, down=None, events=None, seed=1, **tcp) -> LinkEmulator:
    spec = write_spec(tmp_path / "spec.json", hosts.link_specs(up, down), seed, events, **tcp)
    emulator = LinkEmulator(spec, tmp_path / "link-emulator.log")
    emulator.wait_ready()
    return emulator


# --- through the emulator ----------------------------------------------------------------


def test_a_busy_link_delays_and_loses_in_bursts_as_its_profile_says(need_links, tmp_path):
    # 3 links × both ways × 300 packets: 1800 packets, ~60 loss bursts
    report = run_selftest(BUSY_NO_STALLS, 3.0, rate_hz=100.0, robots=3, log_dir=tmp_path)
    for name, measured in report["directions"].items():
        assert abs(measured["delay_mean_s"] - 0.020) < 0.005, (name, measured)
        assert 0.003 < measured["delay_std_s"] < 0.010, (name, measured)
        assert measured["held_by_stall"] == 0 and measured["emulator"]["lost_write"] == 0
    lost = sum(d["lost"] for d in report["directions"].values())
    sent = sum(d["sent"] for d in report["directions"].values())
    bursts = sum(d["loss_bursts"] for d in report["directions"].values())
    assert 0.05 <= lost / sent <= 0.15, report["directions"]
    assert 2.0 <= lost / bursts <= 4.5, report["directions"]


def test_a_perfect_link_loses_nothing_and_adds_next_to_no_delay(need_links, tmp_path):
    report = run_selftest(PROFILES["perfect"], 1.0, rate_hz=50.0, log_dir=tmp_path)
    for name, measured in report["directions"].items():
        assert measured["sent"] == measured["received"] == 50, (name, measured)
        assert measured["lost"] == measured["duplicates"] == 0
        assert measured["delay_p50_s"] < 0.003, (name, measured)


ECHO_SERVER = """
import socket, sys
server = socket.socket()
server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
server.bind((sys.argv[1], int(sys.argv[2])))
server.listen(1)
print("listening", flush=True)
conn, _ = server.accept()
print(conn.getsockopt(socket.IPPROTO_TCP, socket.TCP_CONGESTION, 16).strip(b"\\0").decode(),
      flush=True)
while data := conn.recv(65536):
    conn.sendall(data)
conn.close()
"""

ECHO_CLIENT = """
import json, os, socket, sys, threading, time
payload = os.urandom(int(sys.argv[3]))
conn = socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=20.0)
start = time.monotonic()
got = []
reader = threading.Thread(target=lambda: [got.append(c) for c in iter(lambda: conn.recv(65536), b"")])
reader.start()
conn.sendall(payload)
conn.shutdown(socket.SHUT_WR)
reader.join(20.0)
congestion = conn.getsockopt(socket.IPPROTO_TCP, socket.TCP_CONGESTION, 16)
print(json.dumps({"same": b"".join(got) == payload, "s": time.monotonic() - start,
                  "congestion": congestion.strip(b"\\0").decode()}))
"""


def test_the_kernels_tcp_carries_data_through_a_lossy_link(need_links, tmp_path):
    """...with the congestion control, the retransmission timeout's floor and the
    immediate acknowledgements the spec asks for at both ends (reno here, whatever the
    namespaces' default), set on the link's routes."""
    lossy = dict(profile_table(PROFILES["perfect"]), name="lossy", delay_s=0.002, loss_rate=0.05)
    with LinkHosts(["r1"]) as hosts:
        emulator = start_emulator(
            hosts, tmp_path, lossy, tcp_congestion_control="reno", tcp_rto_min_ms=20,
            tcp_quickack=True,
        )  # fmt: skip
        for namespace in (hosts.ground.name, hosts.robot("r1").name):
            routes = subprocess.run(["ip", "-n", namespace, "route", "show"],
                                    capture_output=True, text=True, check=True).stdout  # fmt: skip
            # (ip shows the kernel's own route metric as locked: `rto_min lock 20ms`)
            assert "congctl reno" in routes and re.search(r"rto_min (lock )?20ms", routes), routes
            assert "quickack 1" in routes, routes
        with emulator:
            ground_ip = hosts.ground_ip("r1")
            server = subprocess.Popen(
                hosts.ground.wrap([sys.executable, "-c", ECHO_SERVER, ground_ip, str(PORT)]),
                stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            try:
                assert server.stdout.readline().strip() == "listening"
                client = subprocess.run(
                    hosts.robot("r1").wrap(
                        [sys.executable, "-c", ECHO_CLIENT, ground_ip, str(PORT), "100000"]
                    ),
                    capture_output=True, text=True, timeout=30.0,
                )  # fmt: skip
                accepted_congestion = server.stdout.readline().strip()
            finally:
                server.kill()
                server.wait()
            assert client.returncode == 0, client.stderr
            assert json.loads(client.stdout)["same"]
            # the dialled end and the accepted one ran the route's congestion control
            assert json.loads(client.stdout)["congestion"] == accepted_congestion == "reno"
            counts = emulator.stop()
            assert emulator.process.returncode == 0
        assert counts is not None
        up, down = counts["r1"]["up"], counts["r1"]["down"]
        assert up["bytes_in"] > 100_000 and down["bytes_in"] > 100_000
        assert up["lost"] > 0 and down["lost"] > 0  # TCP made up for real losses
        assert up["delivered"] == up["packets_in"] - up["lost"] - up["lost_write"]
        assert [x for x in leftovers(hosts) if ":" in x] == []  # devices gone on SIGTERM
    assert leftovers(hosts) == []


UDP_ECHO = """
import socket, sys
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind((sys.argv[1], int(sys.argv[2])))
print("listening", flush=True)
while True:
    data, peer = sock.recvfrom(2048)
    sock.sendto(data, peer)
"""

# One probe per line read: "reply RTT_S" or "silent" (nothing back in the wait given)
UDP_PROBE = """
import socket, sys, time
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
peer = (sys.argv[1], int(sys.argv[2]))
print("ready", flush=True)
for n, line in enumerate(sys.stdin):
    wait_s = float(line)
    sock.settimeout(wait_s)
    start = time.monotonic()
    sock.sendto(str(n).encode(), peer)
    answer = "silent"
    while time.monotonic() - start < wait_s:
        try:
            if sock.recv(2048) == str(n).encode():
                answer = f"reply {time.monotonic() - start}"
                break
        except (TimeoutError, ConnectionRefusedError):
            break
    print(answer, flush=True)
"""


def test_cut_heal_commands_and_a_scripted_event_and_nothing_left_when_killed(need_links, tmp_path):
    slow = {"name": "slow", "delay_s": 0.1}
    events = [{"at_s": 0.5, "robot_id": "r1", "profile": slow}]
    with LinkHosts(["r1"]) as hosts:
        emulator = start_emulator(hosts, tmp_path, "perfect", events=events)
        ground_ip = hosts.ground_ip("r1")
        server = subprocess.Popen(
            hosts.ground.wrap([sys.executable, "-c", UDP_ECHO, ground_ip, str(PORT)]),
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        prober = subprocess.Popen(
            hosts.robot("r1").wrap([sys.executable, "-c", UDP_PROBE, ground_ip, str(PORT)]),
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip

        def probe(wait_s: float) -> float | None:
            prober.stdin.write(f"{wait_s}\n")
            prober.stdin.flush()
            answer = prober.stdout.readline().split()
            return float(answer[1]) if answer[0] == "reply" else None

        try:
            assert server.stdout.readline().strip() == "listening"
            assert prober.stdout.readline().strip() == "ready"
            # the scripted event, half a second after ready: 100 ms each way from then on
            assert eventually(lambda: any(x.startswith(EVENT) for x in emulator.lines), 5.0)
            event = json.loads(next(x for x in emulator.lines if x.startswith(EVENT))[len(EVENT) :])
            assert event["profile"] == "slow" and 0.5 <= event["applied_at_s"] < 0.7
            rtt_s = probe(2.0)
            assert rtt_s is not None and 0.2 <= rtt_s < 0.5
            emulator.set_profile("r1", "perfect")  # a command on stdin, applied at once
            rtt_s = probe(1.0)
            assert rtt_s is not None and rtt_s < 0.05
            emulator.cut("r1")
            assert probe(0.3) is None  # silence: no reply, no error
            assert emulator.counts()["r1"]["up"]["cut"] is True
            emulator.heal("r1")
            assert probe(1.0) is not None
            with pytest.raises(FleetError, match="no link for robot 'r9'"):
                emulator.cut("r9")
            emulator.kill()  # SIGKILL: its devices go with its fds
            assert eventually(lambda: [x for x in leftovers(hosts) if ":" in x] == [], 5.0)
        finally:
            for child in (prober, server):
                child.kill()
                child.wait()
            emulator.stop()
    assert leftovers(hosts) == []


def test_the_emulator_exits_0_on_sigint_its_half_made_links_go_and_it_ends_with_them(
    need_links, tmp_path
):
    with LinkHosts(["r1", "r2"]) as hosts:
        links = hosts.link_specs("wlan-good")
        links[1]["robot_ns"] = "zf-no-such-namespace"  # the second link cannot be made
        spec = tmp_path / "bad.json"
        spec.write_text(json.dumps({"links": links}))
        bad = LinkEmulator(spec, tmp_path / "bad.log")
        with pytest.raises(FleetError, match="cannot make the links"):
            bad.wait_ready()
        assert bad.stop() is None and bad.process.returncode == 1
        assert sorted(leftovers(hosts)) == sorted(hosts.namespace_names())  # namespaces only
        emulator = start_emulator(hosts, tmp_path, "wlan-good")
        os.killpg(emulator.process.pid, signal.SIGINT)
        assert emulator.process.wait(10.0) == 0
        assert set(emulator.stop()) == {"r1", "r2"}
        assert sorted(leftovers(hosts)) == sorted(hosts.namespace_names())
        # the namespaces deleted under a running emulator: its devices go, and so does it
        emulator = start_emulator(hosts, tmp_path, "wlan-good")
        hosts.close()
        assert emulator.process.wait(10.0) == 0
        assert emulator.stop() is not None
    assert leftovers(hosts) == []


# --- without root ------------------------------------------------------------------------


def _link(**changes):
    link = {"robot_id": "r1", "robot_ns": "zf1", "ground_ns": "zfg1", "robot_ip": "10.0.0.2",
            "ground_ip": "10.0.0.1", "up": "wlan-busy", "down": {"based_on": "wlan-poor"}}  # fmt: skip
    return dict(link, **changes)


def test_a_spec_names_what_is_wrong_with_it():
    spec = spec_of({"seed": 3, "links": [_link(slot=5)], "events": [
        {"at_s": 2, "robot_id": "r1", "heal": True},
        {"at_s": 1, "robot_id": "r1", "cut": True, "direction": "up"},
    ]})  # fmt: skip
    assert spec.links[0].robot_dev == "zfu5" and spec.links[0].ground_dev == "zfd5"
    assert spec.links[0].down.delay_s == PROFILES["wlan-poor"].delay_s
    assert [(e.at_s, e.cut, e.directions) for e in spec.events] == [
        (1.0, True, ("up",)), (2.0, False, ("up", "down"))
    ]  # fmt: skip
    assert spec.tcp_congestion_control is None and spec.tcp_rto_min_ms is None
    assert spec.tcp_quickack is False  # the kernel's delayed ACKs unless asked
    assert spec_of({"links": [_link()], "tcp_quickack": True}).tcp_quickack is True
    chosen = spec_of({"links": [_link()], "tcp_congestion_control": "cubic"})
    assert chosen.tcp_congestion_control == "cubic"
    for raw, said in [
        ({"links": [_link()], "tcp_congestion_control": "cubic; reboot"},
         "tcp_congestion_control must name a TCP congestion"),
        ({"links": [_link()], "tcp_congestion_control": 1}, "tcp_congestion_control"),
        ({"links": [_link()], "tcp_rto_min_ms": 0}, "tcp_rto_min_ms must be a whole number"),
        ({"links": [_link()], "tcp_rto_min_ms": 2.5}, "tcp_rto_min_ms must be a whole number"),
        ({"links": [_link()], "tcp_quickack": 1}, "tcp_quickack must be true or false"),
        ({"links": []}, "links must be a non-empty list"),
        ({"links": [_link(up="wlan-moon")]}, "wlan-moon"),
        ({"links": [_link(down={"delay_s": -1})]}, "delay_s=-1"),
        ({"links": [_link(), _link(slot=1)]}, "a robot has two links"),
        ({"links": [_link()], "events": [{"at_s": 1, "robot_id": "r2", "cut": True}]},
         "no link for robot 'r2'"),
        ({"links": [_link()], "events": [{"robot_id": "r1", "cut": True}]}, "at_s"),
        ({"links": [_link()], "events": [{"at_s": 1, "robot_id": "r1", "cut": True,
                                          "heal": True}]}, "exactly one"),
        ({"links": [_link()], "events": [{"at_s": 1, "robot_id": "r1", "cut": False}]},
         "cut must be true"),
    ]:  # fmt: skip
        with pytest.raises(FleetError, match=said):
            spec_of(raw)


def test_the_self_tests_figures_count_bursts_duplicates_and_delays():
    arrivals = [(0, 0.0, 0.010), (3, 0.3, 0.320), (3, 0.3, 0.321), (4, 0.4, 0.430), (8, 0.8, 0.81)]
    figures = direction_figures([{"sent": 10, "arrivals": arrivals}])
    # missing: 1 2 | 5 6 7 | 9 (a trailing burst counts)
    assert figures["lost"] == 6 and figures["loss_bursts"] == 3
    assert figures["mean_burst_packets"] == 2.0 and figures["loss_rate"] == 0.6
    assert figures["duplicates"] == 1 and figures["received"] == 4
    assert figures["delay_p50_s"] == pytest.approx(0.010)
    assert figures["delay_mean_s"] == pytest.approx(0.0175)
    assert figures["delay_max_s"] == pytest.approx(0.030)


def test_a_runs_link_events_reach_the_emulator_at_their_times(tmp_path, need_links):
    """`fleet sim --distributed`'s links (fleet/sim/emulated_links.py): each robot's
    profile, and the scenario's [[link_events]] sent at t0 + at_s."""
    from fleet.scenario import LinkEventConfig
    from fleet.scenario_files import load_scenario
    from fleet.sim.emulated_links import EmulatedLinks

    base = load_scenario("paper-case-1")
    robots = [base.robots[0].model_copy(update={"link_profile": "wlan-poor"}), *base.robots[1:]]
    events = [
        LinkEventConfig(at_s=0.1, robot_id="r2", cut=True),
        LinkEventConfig(at_s=0.2, robot_id="r3", profile="wlan-good"),
    ]
    scenario = base.model_copy(update={"robots": robots, "link_events": events})
    (tmp_path / "logs").mkdir()
    ring = ["r1", "r2", "r3", "r4", "r5"]
    links = EmulatedLinks(scenario, ring, "wlan-busy", tmp_path, seed=1)
    try:
        links.start()
        names = links.hosts.namespace_names()
        assert len(links.listen()) == 5 and links.listen()[0].endswith(":0")
        r2_ip = links.hosts.ground_ip("r2")
        endpoints = links.endpoints("r2", {"a": ["tcp/127.0.0.1:7447", f"tcp/{r2_ip}:9"]})
        assert endpoints == [f"tcp/{r2_ip}:9"]
        # a robot's udp link carries its reliable streams and a best-effort lane
        udp = EmulatedLinks(scenario, ring, "wlan-busy", tmp_path, seed=1, transport="udp")
        udp.hosts = links.hosts
        assert udp.listen()[1] == f"udp/{r2_ip}:0?rel=1;mixed_rel=1"
        router_said = [f"udp/{r2_ip}:9?mixed_rel=1;rel=1", "tcp/127.0.0.1:7447"]
        assert udp.endpoints("r2", {"a": router_said}) == [f"udp/{r2_ip}:9?rel=1;mixed_rel=1"]
        assert udp.client_config([f"udp/{r2_ip}:9"], None) is None
        quic = EmulatedLinks(scenario, ring, "wlan-busy", tmp_path, seed=1, transport="quic")
        quic.hosts = links.hosts
        config = quic.client_config([f"quic/{r2_ip}:9"], tmp_path / "ca.pem")
        assert config["transport"]["link"]["tls"] == {
            "root_ca_certificate": str(tmp_path / "ca.pem")
        }
        with pytest.raises(FleetError, match="does not listen on quic on r2's link"):
            quic.endpoints("r2", {"a": ["tcp/127.0.0.1:7447", f"tcp/{r2_ip}:9"]})
        links.schedule(time.time())
        assert eventually(lambda: len(links.applied) == 2, 10.0)
        summary = links.stop()
    finally:
        links.close()
    assert summary["profiles"] == {"r1": "wlan-poor", "r2": "wlan-busy", "r3": "wlan-busy",
                                   "r4": "wlan-busy", "r5": "wlan-busy"}  # fmt: skip
    counts = summary["counts"]
    assert counts["r2"]["up"]["cut"] and counts["r2"]["down"]["cut"]
    assert (
        counts["r3"]["up"]["profile"] == "wlan-good"
        and counts["r1"]["up"]["profile"] == "wlan-poor"
    )
    assert [e["robot_id"] for e in summary["events"]] == ["r2", "r3"]
    assert not set(names) & set(netns.namespaces())  # the robots' namespaces went


# a handover is the lease noticing the cut link (1 s), the first router's endpoint
# timing out (the open timeout, 1 s) and the other's answering: well inside this
HANDOVER_MAX_S = 6.0


def test_the_links_bench_measures_a_fleet_on_busy_links_and_a_handover(need_links, tmp_path):
    """`fleet bench links --handover-only` on three robots on wlan-busy links over tcp:
    two WLAN cells, r1 and r2 on cell a's router (the ground station's), r3 on cell b's,
    meshed with it, and r2 moving to cell b at 4 s (its link to a cut, its link to b
    opened), then e-stops. r3 is heard through the mesh all along; r2's session finds cell
    b's router by itself, and every robot is back behind its own front. (The table's
    other rows are the same measurement on one cell: `fleet bench links`.)"""
    import subprocess
    import sys

    from fleet.recording import read_recording

    argv = [sys.executable, "-m", "fleet.cli", "bench", "links", "--json", "--scenario",
            "paper-exp-1", "--profiles", "wlan-busy", "--transports", "tcp", "--handover-only",
            "--estop-rounds", "2", "--handover-at-s", "4", "--keep", str(tmp_path)]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(done.stdout)
    assert report["links"] == []
    row = report["handover"]["row"]
    assert (row["profile"], row["transport"]) == ("wlan-busy", "tcp")
    assert set(row) == {
        "profile", "transport", "settle_time_s", "truth_final_m", "truth_spacing_final_rad",
        "stale_s_max", "target_age_p50_ms", "target_age_p99_ms", "estop_p50_ms",
        "estop_p99_ms", "estop_max_ms", "estop_missed", "bytes_per_s_per_robot", "reconnects",
        "wheel_setpoints", "bad_wheel_commands", "stalls", "between_stalls", "resettle_due",
        "resettled", "resettle_s_max", "tcp_congestion_control", "stream_hz", "tcp_rto_min_ms",
        "tcp_quickack",
    }  # fmt: skip
    # the links' TCP connections ran a stock Linux's congestion control at both ends, as
    # their sockets say, whatever this machine's default
    assert row["tcp_congestion_control"] == {"ground": "cubic", "robots": "cubic"}
    assert row["stream_hz"] == 25.0 and row["tcp_rto_min_ms"] == 20 and row["tcp_quickack"]
    # every command a robot got over its lossy link was finite and within its limit
    assert row["wheel_setpoints"] > 3 * 2 * 100 and row["bad_wheel_commands"] == 0
    assert row["estop_missed"] == 0 and 0 < row["estop_p50_ms"] <= row["estop_max_ms"] < 2000
    assert 0 < row["target_age_p50_ms"] <= row["target_age_p99_ms"]
    # r2's handover is one reconnect and its outage its stale time, more or less
    assert row["bytes_per_s_per_robot"] > 1000 and row["reconnects"] >= 1
    assert row["stale_s_max"] >= report["handover"]["handover_s"] - 0.5
    # the robots' sessions ran over their links, not the loopback
    assert 'connect = ["tcp/10.231.' in (tmp_path / "handover" / "r1.toml").read_text()
    handover = report["handover"]
    assert report["handover_s"] == handover["handover_s"]
    assert handover["robot_id"] == "r2" and handover["at_s"] == 4.0
    assert handover["handover_s"] is not None and handover["handover_s"] < HANDOVER_MAX_S
    assert handover["kept_places"], handover
    assert handover["modes_at_end"] == {"r1": "running", "r2": "running", "r3": "running"}
    out = tmp_path / "handover"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["links"]["events"] == [{"at_s": 4.0, "robot_id": "r2", "handover": "b"}]
    counts = summary["links"]["counts"]
    assert set(counts) == {"r1", "r2", "r2@2", "r3"}
    assert counts["r2@2"]["up"]["delivered"] > 100  # r2 spoke over its cell-b link
    assert (out / "logs" / "router-b.log").read_text().startswith("router: tcp/10.231.")
    # both routers thinned the per-tick streams on the robots' links (their devices), so a
    # robot heard its neighbours at 25 Hz; the recorder, on the loopback, heard every state
    for log in ("router.log", "router-b.log"):
        said = (out / "logs" / log).read_text()
        assert "robots' states and the target at most 25 Hz on zfd" in said, said
    # r3, in cell b from the start, was heard through the mesh all along: never a gap of a
    # lease, which losing its path would cost at the least (a loss burst on its busy link
    # can hold up cubic's retransmissions, and so its states, for most of one)
    recording = read_recording(out / "run.mcap")
    states = [r.message for r in recording["RobotState"]]
    r3 = sorted(s.stamp_s for s in states if s.robot_id == "r3" and s.mode == "running")
    assert r3 and max(b - a for a, b in itertools.pairwise(r3)) < defaults.ZENOH_LEASE_MS / 1000
    gaps = sorted(b - a for a, b in itertools.pairwise(r3))
    assert gaps[len(gaps) // 2] < 0.03  # every tick's state: 50 Hz, not the links' 25
    # wlan-busy stalls every 10 s for 0.15 s, from the emulator's start (before t0): the
    # 14 s run holds one or two, and r1's states sent in a stall reached the recorder
    # after it ended
    # (the summary's run to its snapshot, a little past 14 s; the row's to 14 s, clipped)
    stalls = [(a, min(b, 14.0)) for a, b in summary["links"]["stalls_s"]["r1"] if a < 14.0]
    assert 1 <= len(stalls) <= 2 and row["stalls"] == len(stalls)
    whole = [(a, b) for a, b in stalls if 0 < a < b < 14]  # neither end clipped
    assert all(b - a == pytest.approx(0.15, abs=1e-3) for a, b in whole)
    assert all(b2 - b1 == pytest.approx(10.0, abs=1e-3) for (b1, _), (b2, _) in
               itertools.pairwise(whole))  # fmt: skip
    # an interval before each stall and after the last, but none of no length
    empty = (stalls[0][0] <= 0) + (stalls[-1][1] >= 14)
    assert len(row["between_stalls"]) == len(stalls) + 1 - empty
    t0_s = recording["Mission"][-1].message.t0_s
    r1 = [r for r in recording["RobotState"] if r.message.robot_id == "r1"]
    for begin_s, end_s in whole:
        held = [r.log_time_ns * 1e-9 - (t0_s + end_s) for r in r1
                if begin_s + 0.03 < r.message.stamp_s - t0_s < end_s - 0.03]  # fmt: skip
        assert held, (begin_s, end_s)  # r1 sends a state every 20 ms: some were held
        assert all(late_s > -0.005 for late_s in held), (begin_s, held)


def test_a_failed_ip_batch_says_why_on_the_one_line_a_run_reports():
    """A run reports the last line of the emulator's log: the kernel's reason must be on
    it, not on the line before "Command failed"."""
    import shutil

    from fleet.sim.link_emulator import _ip_batch

    assert shutil.which("ip"), "iproute2 is a dependency of the emulated links"
    with pytest.raises(FleetError) as err:  # no such device: nothing changes
        _ip_batch(["link set dev nosuchdev0 up"])
    said = str(err.value)
    assert "\n" not in said, said
    assert 'Cannot find device "nosuchdev0"; Command failed -:1' in said
