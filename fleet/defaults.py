"""Every default value the project ships, in one place.

Models, simulators and command-line options read their defaults from here, so a
default is changed once and stays the same on the robot, the ground station and in
simulation. SI units throughout; the unit is in each name.
"""

from __future__ import annotations

# --- Formation metrics: when does a formation count as settled ------------------------
SETTLE_RADIUS_ERR_M = 0.02
SETTLE_SPACING_ERR_RAD = 0.03490658503988659  # 2 degrees
SETTLE_PHASE1_ERR_RAD = 0.03490658503988659  # 2 degrees

# --- Controller gains and limits: the paper's Table 1, case 1 -----------------------------
KP = 0.3
KPHI = 0.3
KREP = 0.2
RHO0_M = 0.5
BIAS_M = 0.1
V_MAX_M_S = 1.5
W_MAX_RAD_S = 1.5
REPULSION = "paper"
SPACING_LAW = "paper"
DROPOUT = "hold"  # robots that drop out leave their slots empty (or "redistribute")

# A run keeps every step in memory (72 bytes a robot-step): cap the steps and the trace.
MAX_STEPS = 10_000_000
TRACE_MAX_BYTES = 2 * 1024**3

# Desired spacings must sum to 2π (mod 2π) within this, so printed values such as
# 1.5708 for π/2 are accepted.
SPACING_SUM_TOLERANCE_RAD = 1e-3
# Two robots whose slots (radius and phase) lie closer than this share one: no formation
# can have both there, so a formation that gives two robots one slot is refused.
SHARED_SLOT_TOLERANCE_M = 1e-6

# --- Monte-Carlo initial poses: uniform in an annulus around the target -----------------
MONTE_CARLO_ANNULUS_M = (2.0, 5.0)
# a run whose start is unusable (fleet.starts) is drawn again, at most this many times
MONTE_CARLO_REDRAWS_MAX = 1000

# --- Firmware bridge: serial protocol, simulated motor controller, EKF -------------------
# (firmware_bridge/ and robot_agent/ read their defaults from this section)
SERIAL_PROTOCOL_VERSION = 3
# Firmware versions this host commands: version 2 firmware in a version-2 session (no
# wiring corrections, no CONFIGURE_REPLY), version 1 firmware in compatibility mode (no
# STATS, no handshake requirement, telemetry rate checked against the host's own baud rate).
SERIAL_SUPPORTED_PROTOCOL_VERSIONS = (1, 2, 3)
SERIAL_STATS_INTERVAL_S = 1.0  # the host asks a version-2 or -3 MCU for its STATS this often
SIM_BOOT_COUNT = 1  # the simulated MCU's boot counter at start
# The simulated motor controllers' URL schemes (docs/firmware-bridge.md), the default first:
# the firmware inside the agent's process, or in a process of its own behind a pty.
SIM_MOTOR_SCHEMES = ("loopback", "sim-pty")
# The reference C firmware in a process of its own, behind a pty: the AVR binary in simavr,
# or the hosted build (firmware_bridge.process_motor); `fleet sim --backend avr|hosted`.
FIRMWARE_PROCESS_SCHEMES = ("sim-avr", "sim-hosted")
SIM_BACKENDS = (*SIM_MOTOR_SCHEMES, "avr", "hosted")  # fleet sim --distributed --backend
SERIAL_BAUDRATE = 115200
SERIAL_HANDSHAKE_TIMEOUT_S = 1.0
SERIAL_REOPEN_BACKOFF_MIN_S = 0.05
SERIAL_REOPEN_BACKOFF_MAX_S = 1.0
SERIAL_HELLO_REPEAT_S = 0.2  # HELLO is repeated this often until HELLO_REPLY
SERIAL_READ_TIMEOUT_S = 0.05  # the reader thread wakes at least this often
# A write that cannot complete in this time raises instead of blocking: well below the
# watchdog, so a stuck write never holds up the agent's loop past it.
SERIAL_WRITE_TIMEOUT_S = 0.05
# The host never commands a wheel faster than this, whatever a firmware advertises.
SERIAL_HOST_MAX_WHEEL_SPEED_RAD_S = 100.0
# The link keeps PONGs that no ping() claimed for this long, then drops them.
SERIAL_PONG_KEEP_S = 10.0
WATCHDOG_S = 0.2  # linorobot2 brakes after 200 ms without a command
# An agent on its way out sends STOP this many times, this far apart: a frame damaged on a
# noisy line must not leave the wheels turning until the watchdog (spaced out, one burst
# of noise does not take them all: 5 ms is about 57 bytes at 115200 baud).
EXIT_STOP_FRAMES = 3
EXIT_STOP_GAP_S = 0.005
TELEMETRY_HZ = 100.0
# The robot as the host believes it to be (nominal geometry).
WHEEL_RADIUS_M = 0.033
WHEEL_SEPARATION_M = 0.16
ENCODER_COUNTS_PER_REV = 1440
MAX_WHEEL_SPEED_RAD_S = 20.0  # 0.66 m/s at the wheel rim
MAX_WHEEL_ACCEL_RAD_S2 = 60.0
# Simulated motor controller: how the real robot differs from nominal, and its sensors.
SIM_WHEEL_TIME_CONSTANT_S = 0.05
SIM_WHEEL_RADIUS_MISMATCH = 0.01  # left radius r·(1 + m/2), right r·(1 − m/2)
SIM_WHEEL_SEPARATION_ERROR = 0.02  # true separation = nominal·(1 + e)
# Both wheels' mean radius off nominal (tyre compression, wear): an assumption, 0.5 % is
# 0.17 mm on a 33 mm wheel. Scales distance and turn rate alike; a square nearly hides it.
SIM_WHEEL_RADIUS_ERROR = 0.005
SIM_WHEEL_SLIP_STD = 0.0  # relative per-step wheel slip, off by default
SIM_GYRO_NOISE_DENSITY_RAD_S_SQRT_HZ = 8.726646259971648e-05  # 0.005 °/s/√Hz (MPU-6050)
SIM_GYRO_BIAS_STD_RAD_S = 0.03490658503988659  # 2 °/s zero-rate offset, uncalibrated
SIM_GYRO_BIAS_WALK_RAD_S_SQRT_S = 2e-05  # slowly wandering bias (random walk)
# Gyro scale-factor error: gyro = (1 + s)·rate + bias + noise. Sensitivity scale factor
# tolerance at 25 °C: MPU-6050 ±3 % (datasheet PS-MPU-6000A rev 3.4, §6.1), ICM-42688-P
# ±0.5 % (recalled from its datasheet, not re-checked); 1 % assumes a mid-range part.
SIM_GYRO_SCALE_ERROR = 0.01
SIM_ACCEL_NOISE_DENSITY_M_S2_SQRT_HZ = 0.0039  # 400 µg/√Hz
SIM_FIRMWARE_NAME = "fleetsim"
SIM_SEED = 0
SIM_RECEIVED_LOG_MAX = 10_000  # the simulator keeps this many received messages (newest)
SIM_FRAME_FAULT_RATE = 0.0  # frames damaged on the simulated serial line (both ways)
# EKF (robot_agent/ekf.py): process noise and how far wheel odometry is trusted.
EKF_ACCEL_NOISE_M_S2_SQRT_S = 2.0  # white linear-acceleration noise (velocity random walk)
EKF_ANGULAR_ACCEL_NOISE_RAD_S2_SQRT_S = 6.0
EKF_GYRO_BIAS_WALK_RAD_S_SQRT_S = 2e-05
EKF_GYRO_BIAS_STD_RAD_S = 0.05  # prior on the start-up gyro offset
EKF_GYRO_NOISE_DENSITY_RAD_S_SQRT_HZ = 8.726646259971648e-05  # as the datasheet says
EKF_ODOM_RADIUS_UNCERTAINTY = 0.02  # relative wheel-radius uncertainty (per wheel)
EKF_ODOM_SEPARATION_UNCERTAINTY = 0.05  # relative wheel-separation uncertainty
# Systematic errors the filter does not estimate (gyro scale, wheel radii) make heading and
# distance errors grow with the angle turned and the distance driven, not with √time. They
# are modelled as process noise: heading variance grows by σ_s²·EKF_SYSTEMATIC_TURN_RAD per
# radian turned, position variance along the track by σ_d²·EKF_SYSTEMATIC_DISTANCE_M per
# metre. That matches a constant error after that much turn (distance); see the NEES tests.
EKF_GYRO_SCALE_STD = 0.01  # relative gyro scale-factor uncertainty
EKF_ODOM_SCALE_STD = 0.01  # relative uncertainty of the distance wheel odometry measures
EKF_SYSTEMATIC_TURN_RAD = 3.141592653589793
EKF_SYSTEMATIC_DISTANCE_M = 1.0
EKF_STATIONARY_FRAMES = 5  # frames with no tick on either wheel before a zero-velocity update
EKF_STATIONARY_V_STD_M_S = 1e-4  # how still "stationary" is: forward speed
EKF_STATIONARY_OMEGA_STD_RAD_S = 1e-4  # and yaw rate
# Odometry: a tick delta above (max wheel speed · dt · counts/2π) · margin + slack counts is
# not motion but a reset or corruption: the interval is dropped and odometry re-baselines.
ODOM_TICK_JUMP_MARGIN = 1.5
ODOM_TICK_JUMP_SLACK_COUNTS = 2

# --- The fleet over Zenoh: agents, ground station, simulated fleet ------------------------
LOOP_HZ = 50.0  # the agent's control loop
TARGET_HZ = 50.0  # the ground station's target state
TARGET_TIMEOUT_S = 0.5  # a target older than this stops the robot (mode `waiting`)
STATE_TIMEOUT_S = 0.5  # a neighbour's state older than this is ignored
# The roster: every agent's newest state in brief, from the ground station, so that an
# agent hears at full rate only the robots that matter to it now (fleet.roster)
ROSTER_HZ = 10.0
ROSTER_MEMORY_S = 5.0  # an agent not heard for this long leaves the roster
# how late a roster's news can be, besides two periods: transit, a short stall, the
# full-rate subscription's set-up (the watch radius covers what robots close in this time)
ROSTER_SLACK_S = 0.2
# a message stamped further than this from the receiver's clock is dropped as stale
# (real time only; an e-stop never is): clocks synchronised by chrony agree to milliseconds
STAMP_WINDOW_S = 5.0
# a long-running ground station says how many messages it dropped at most this often
REJECTION_REPORT_S = 5.0
FLEET_ID = "sim"
# The live Foxglove view (`ground-station view`): loopback unless told otherwise, on
# Foxglove's usual port, redrawn this often.
VIEW_HOST = "127.0.0.1"
VIEW_PORT = 8765
VIEW_HZ = 20.0
# Messages a viewer may fall behind before the view's server drops its oldest (the SDK's
# own default): a viewer that stops reading loses its frames, never the fleet's time.
VIEW_BACKLOG_MESSAGES = 1024
VIEW_BACKLOG_MAX_MESSAGES = 1_000_000
MESSAGE_MAX_BYTES = 64 * 1024  # a payload above this is dropped before it is parsed
ZENOH_LOCAL_ROUTER = "tcp/127.0.0.1:7447"
# Transport lease (ms) and keep-alives per lease: a frozen or unreachable node is noticed
# after about one lease. 250 ms was the lowest with no false losses on a loaded machine.
ZENOH_LEASE_MS = 1000
ZENOH_KEEP_ALIVE = 4
# A session handshake not answered within this gives up and the connection is tried
# again; zenoh's default (10 s) kept a robot whose link healed away for up to 10 s more,
# stuck in a handshake whose first message the partition had swallowed.
ZENOH_OPEN_TIMEOUT_MS = 1000
# A message sent with BLOCK congestion control to a link whose queue stays full (a robot
# whose network vanished: its TCP buffer fills) waits at most this long, then that link is
# closed. Zenoh's default (5 s) held the router's forwarding of everyone else's traffic
# for 5 s when one robot's veth link went down; a lease's worth bounds the stall.
ZENOH_BLOCK_WAIT_BEFORE_CLOSE_US = ZENOH_LEASE_MS * 1000
# Zenoh's shared memory, off: a fleet's sessions are on different machines. On one machine
# Zenoh's default put every message over 3 kB (the roster, past about eleven robots) into a
# 16 MB pool that each receiving session maps and touches: 20 MB more per agent, and the
# bytes a robot would send over its WLAN not sent at all.
ZENOH_SHARED_MEMORY = False
# Reconnect pacing: a restarted router is rejoined within about 0.35 s.
ZENOH_RETRY_PERIOD_INIT_MS = 100
ZENOH_RETRY_PERIOD_MAX_MS = 500
ZENOH_RETRY_PERIOD_INCREASE = 1.5
QUERY_TIMEOUT_S = 2.0  # mission and fleet-status queries
# After its router comes back an agent asks for the mission and the status this many
# times, this far apart, until each is answered: a query made as the session returns can
# find no route to the ground station yet.
ASK_AGAIN_TRIES = 5
ASK_AGAIN_GAP_S = 0.5
# A one-shot command (estop, mission push) gives up on an absent router after this long,
# saying that nothing was sent; the long-running ones wait for it as long as it takes.
ONE_SHOT_ROUTER_WAIT_S = 5.0
# `ground-station estop` repeats the e-stop this often until every live robot's state
# shows it (a lossy link may lose one), for at most ESTOP_CONFIRM_S, then names those
# that have not: a lost e-stop is said, never assumed delivered.
ESTOP_REPEAT_S = 0.05
ESTOP_CONFIRM_S = 2.0
# An agent's clock against the ground station's, from the targets' stamps
# (`fleet.clock_offset`, once CLOCK_OFFSET_SAMPLES targets have come): off by more than
# CLOCK_CORRECT_ABOVE_S it is corrected (and said), off by more than CLOCK_OFFSET_MAX_S the
# robot waits (a clock that far off is a fault to fix, not to hide). The threshold is
# above what a loaded machine's delivery delays add: a 2-core machine three times slower
# made its agents' least delays 10–90 ms, and correcting by them moved their formation.
CLOCK_CORRECT_ABOVE_S = 0.1
CLOCK_OFFSET_SAMPLES = 100
CLOCK_OFFSET_MAX_S = 1.0
CLOCK_CHECK_PERIOD_S = 1.0
# The least delay must be reached often, as the offset filter assumes: at least this share
# of the window's samples within this band of the least. A backlog released at once (a
# WLAN link catching up, a session back after a drop) spreads its delays over hundreds of
# ms with no floor: on wlan-poor it made agents "correct" by 445 ms that were not off.
CLOCK_QUIET_BAND_S = 0.02
CLOCK_QUIET_SHARE = 0.05
MISSION_LEAD_S = 1.0  # a new mission's formation time starts this long after it is issued
# ... and in a simulated fleet in real time, whose processes are up when it is pushed
SIM_MISSION_LEAD_S = 0.2
# The simulated motion-capture feed (`--absolute-pose-hz`): each fix's noise and how old
# it is when it arrives, as a camera system's.
POSE_FIX_STD_M = 0.01
POSE_FIX_STD_RAD = 0.01
POSE_FIX_LATENCY_S = 0.02
# `ground-station start` hears the robots this long first (to refuse a start that an
# e-stop would hold): several of every robot's states at any loop rate from 10 Hz
START_CHECK_LISTEN_S = 0.3
# Lockstep: how long (wall s) an agent waits for the previous tick's states it was told of
# before it goes on without them (a participant that died between two ticks).
LOCKSTEP_INPUT_WAIT_S = 2.0
# An agent whose own state has not come back through the router this long after it
# connected fails (a certificate of another robot's, a policy that does not list it).
# Fifty agents starting at once on two cores took more than 2 s (one in about ten runs).
AGENT_STATE_ECHO_S = 5.0
# An agent that finds its robot id's token held waits this long for that agent's state,
# to say when it was last heard.
AGENT_OTHER_HEARD_WAIT_S = 0.5
# No telemetry for this long and the agent counts its motor-controller link as down (and
# stops commanding). Longer than the firmware's watchdog: a host too busy to read for a
# tenth of a second (a loaded board, many agents on a few cores) is not a silent MCU, and
# 0.1 s stopped the robots there every second or so; the watchdog brakes them anyway if
# the commands stop, which it does not need the host to notice.
AGENT_TELEMETRY_TIMEOUT_S = 0.25
# After its motor controller opens, an agent stands still this long: zero-velocity updates
# teach the EKF the gyro's start-up offset before the robot drives on its heading.
AGENT_STILL_AT_START_S = 1.0
# `robot-agent calibrate`: the smallest UMBmark square (Borenstein's is 4 m)
CALIBRATION_SIDE_MIN_M = 0.25
# SCHED_FIFO priorities Linux takes (`[loop] realtime_priority`; ros2_control asks for 50)
REALTIME_PRIORITY_MIN = 1
REALTIME_PRIORITY_MAX = 99

# Bounds that no real fleet reaches, for every message and the files behind them: a value
# beyond them is a typo, corrupted or hostile.
MAX_COORDINATE_M = 1e6
MAX_SPEED_M_S = 1e3
MAX_RATE_RAD_S = 1e3
MAX_TIME_S = 1e11  # UNIX seconds until the year 5138; simulated time starts at 0
MAX_RATE_HZ = 1000.0  # a loop, stream or roster rate (Hz)
MAX_PERIOD_S = 10.0  # a lockstep tick's period
# The largest number a command-line option takes where it says no other bound: about 31
# years in seconds, past any run; a longer wait would overflow the clock's waits
# (threading.TIMEOUT_MAX is about 9.2e9 s).
OPTION_MAX = 1e9
# What a simulated robot's session runs over on its emulated WLAN link: tcp; quic; or udp,
# a best-effort udp link beside the reliable tcp one (fleet.sim.emulated_links)
LINK_TRANSPORTS = ("tcp", "quic", "udp")
# The TCP congestion control both ends of an emulated link run: Linux's default, what a
# robot's Raspberry Pi OS or Ubuntu and the ground's laptop run unless told otherwise (a
# machine's own default may differ: this VM's is BBR, far kinder to a lossy link).
LINK_TCP_CONGESTION_CONTROL = "cubic"
# The WLAN's routes, on each robot and the laptop (`ip route change … rto_min 20ms
# quickack 1`, docs/deploy.md) and on every emulated link: the floor of TCP's
# retransmission timeout (ms), and every segment acknowledged at once. A lost segment
# holds everything behind it on the connection (an e-stop, a robot's state showing it)
# for a timeout of the round trip plus that floor, doubled at each retransmission lost;
# delayed ACKs add up to 40 ms to the round trip TCP measures. The worst of 20 e-stops
# on wlan-busy: 0.8–1.0 s with the kernel's 200 ms and delayed ACKs, up to 1.07 s with
# 50 ms, 0.07–0.23 s with 20 ms and quickack (docs/scale.md).
WLAN_TCP_RTO_MIN_MS = 20
WLAN_TCP_QUICKACK = True
# A router's WLAN-facing links carry each robot's state and the target at most this often
# (fleet.wlan_thinning): half the tick rate; agents extrapolate between them by stamp.
WLAN_STREAM_HZ = 25.0
