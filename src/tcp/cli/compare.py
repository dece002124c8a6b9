"""``tcp compare``: the thesis's tables across a sweep's child runs (:mod:`tcp.reporting.compare`)."""

from __future__ import annotations


def compare(argv):
    # deferred: MLflow and matplotlib, for `tcp compare` only
    from tcp.reporting.compare import main as compare_main

    return compare_main(argv)
