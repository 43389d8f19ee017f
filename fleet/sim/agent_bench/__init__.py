"""Fleet over Zenoh: real agent processes and router in wall-clock time, and lockstep speed.

`fleet bench agent [--json]`. For each fleet size (`--sizes`, default 5, 10, 20) a real
fleet runs on this machine in real time: a router (`ground-station router`), the ground
station (`ground-station run MISSION --no-router --start`) and one `robot-agent
--stats-out` per robot with a loopback motor controller (`--backend sim-pty`: the simulated
firmware in a process of its own behind a real pty, as an MCU would be), on a ring scenario
of that many robots (`ring_scenario`). Once every agent reports `running`, the fleet runs
`--seconds`; during that window a probe puts timestamped messages at a steady rate on a key
under the fleet's root from one Zenoh session of this process and receives them in another,
both through the router (the raw one-way latency, receive time − send time), and the
agents' CPU time is read from /proc. Then an e-stop Command is published from this process
(its wall time stamped) and the bench waits until every agent reports mode `estop`: the
e-stop latency is the largest, over robots, of (stamp of the robot's first `estop` state −
send time). That state's stamp is the wall time of the tick that sent the firmware its
Stop, read once the tick has taken its inputs and before it computes and sends the Stop:
the figure is command → last robot's zero command, short of it by at most one tick's
compute. On the reference fleet (below), the operator's e-stops follow
(`--estop-rounds`, `operator_estop`): the monitor's `e` key on a pty to every robot in
`estop`, and `ground-station estop` as a new process, from its start to its command heard,
the first run cold. Then everything is stopped (SIGTERM; the agents write their stats) and the stats
are read.

Tick cost (`tick_p50_ms`, `tick_p99_ms`: the tick's compute, the CPU time of the loop's
thread from taking its inputs to publishing its state; its wall time, which adds the
time the process waited for a core, is in the table, and so is the compute less what the
loop's thread spent standing in for the MCU, the loopback firmware's physics and its side
of the wire: what the agent itself computes, as it would on a robot:
`agent_tick_p50_ms`, `agent_tick_p99_ms`), loop jitter (how
late each tick started), target age at command time, memory (`ru_maxrss`) and deadline
misses come from the agents' `--stats-out` files, over their whole run. Start-up
(`agent_start_s`) is from spawning the process to its first wheel command (the Stop at
open, after which the agent prints `waiting for the router`), interpreter and imports
included; the stats' own `first_command_s` counts from the agent object's construction,
after the imports, and is shown next to it in the table.

The top-level figures (tick cost, jitter, target age, Zenoh latency, e-stop, memory and
start-up) are those of the reference fleet: the size closest to `--reference-robots`
(default 10); the table shows them for every size. `fleets` has each size's deadline-miss
rate (misses / ticks over all its agents) and CPU percent (the agents' utime + stime over
the window / the window's wall time × 100; 100 % is one core; with sim-pty the firmware
processes are not counted).

Lockstep speed: `fleet sim SCENARIO --distributed --speedup max --duration-s D --no-plot`
(called in this process, as that command does), with `paper-case-1` for 5 robots and the
ring scenario otherwise; `realtime_factor` of its summary.json, best of `--repeats`.
`python` is the interpreter's `sys.version`: every process of the bench runs on it.

Here: `scenario` (the ring), `probes` (what measures a running fleet), `runner` (one
fleet, one lockstep run), `operator_estop`, `report` (the JSON, the tables, the aims) and
`command` (the arguments and the run of them all).
"""

from fleet.sim.agent_bench.command import add_arguments, run

__all__ = ["add_arguments", "run"]
