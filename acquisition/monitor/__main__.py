"""``python -m acquisition.monitor``: the same as ``run_campaign.py monitor``."""

import sys

from acquisition.monitor.cli import main

sys.exit(main())
