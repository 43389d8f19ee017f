"""`python -m ground_station.cli`: the `ground-station` command."""

import sys

from ground_station.cli import main

sys.exit(main())
