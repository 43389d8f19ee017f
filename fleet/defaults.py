"""Every default value the project ships, in one place.

Models, simulators and command-line options read their defaults from here, so a
default is changed once and stays the same on the robot, the ground station and in
simulation. SI units throughout; the unit is in each name.
"""

from __future__ import annotations

# --- Formation metrics (issue 2): when does a formation count as settled -------------
SETTLE_RADIUS_ERR_M = 0.02
SETTLE_SPACING_ERR_RAD = 0.03490658503988659  # 2 degrees
SETTLE_PHASE1_ERR_RAD = 0.03490658503988659  # 2 degrees

# --- Monte-Carlo initial poses: uniform in an annulus around the target -----------------
MONTE_CARLO_ANNULUS_M = (2.0, 5.0)

# --- Firmware bridge: serial protocol, simulated motor controller, EKF -------------------
# (firmware_bridge/ and robot_agent/ read their defaults from this section)
