"""Compatibility path: online prediction lives in :mod:`tcp.online.predict`.

``from tcp.predict import Predictor`` (the public entry point of tcp 0.x, and in scripts written before
the move) keeps working.
"""

from tcp.online.predict import FramePrediction, PathPrediction, Predictor, Skipped, main, resolve_model

__all__ = ["FramePrediction", "PathPrediction", "Predictor", "Skipped", "main", "resolve_model"]
