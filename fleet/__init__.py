"""zenoh-fleet: cooperative target enclosing and tracking for differential-drive robots.

`fleet` holds what every side shares: the formation control law, scenario models,
the simulators and the command-line entry point.
"""

__version__ = "0.1.0"
