"""Shared by every test folder: helpers in tests/ (waiting.py) import as top-level modules
from the subfolders too, as the subfolders' own helpers do from theirs."""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)

# What a command keeps in the user's own state folder (the view's operator secret) goes to
# a folder of the test run's, which its child processes inherit, and which goes with it.
_STATE = tempfile.mkdtemp(prefix="zenoh-fleet-tests-state-")
os.environ["XDG_STATE_HOME"] = _STATE
atexit.register(shutil.rmtree, _STATE, ignore_errors=True)
