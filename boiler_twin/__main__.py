"""``python -m boiler_twin``: the ``boiler-twin`` command line."""

import sys

from boiler_twin.cli import main

sys.exit(main())
