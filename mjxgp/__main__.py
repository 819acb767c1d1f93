"""``python -m mjxgp ...`` is ``python -m mjxgp.train ...``."""

import sys

from mjxgp.train import main

sys.exit(main())
