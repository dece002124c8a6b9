"""``python -m tcp.reporting.compare``: the same as ``tcp compare``."""

import sys

from tcp.reporting.compare import main

sys.exit(main())
