"""``python -m sim.devices``: serve the simulated devices (see ``sim.devices.main``)."""

import sys

from sim.devices import main

sys.exit(main())
