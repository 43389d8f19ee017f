"""Bring-up tools for a new robot: the wiring check and the odometry and gyro calibration."""
