"""`python -m mission.cli ...`: the `rendezvous` command."""

import sys

from mission.cli.main import main

sys.exit(main())
