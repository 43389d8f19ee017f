"""A simulated motor controller: a pure physics/sensor model and a pty server for it."""
