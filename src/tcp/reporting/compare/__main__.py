"""``python -m tcp.reporting.compare``: the same as ``tcp compare``."""

import sys

from tcp.reporting.compare import main

if __name__ == "__main__":  # not when a package walk imports every module (tests/test_parallel.py)
    sys.exit(main())
