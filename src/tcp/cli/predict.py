"""``tcp predict``: costs for new images, a folder, a run log or a bag (:mod:`tcp.online.predict`)."""

from __future__ import annotations


def predict(argv):
    # deferred: torch and GPyTorch, for `tcp predict` only
    from tcp.online.predict import main as predict_main

    return predict_main(argv)
