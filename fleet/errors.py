"""The one exception type for errors a user can fix (bad files, bad options, missing devices).

The CLI prints such an error as one line and exits non-zero, never with a traceback.
"""


class FleetError(Exception):
    """An error caused by user input or the environment, reported as one clear message."""
