"""``python -m rl_vs_aqc.zoo`` (``make zoo``): rebuild the shipped policies."""

import sys

from rl_vs_aqc.zoo import main

sys.exit(main())
