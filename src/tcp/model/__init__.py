"""The model: TNUD-gated regressors or one pooled (:mod:`tcp.model.gated`: fit, predict, the model file
format and the fit cache), the regression metrics (:mod:`tcp.model.metrics`) and the reliability of its
predictive intervals (:mod:`tcp.model.calibration`); the speed input of a speed-aware model
(:mod:`tcp.model.speed`).

Knows the stages, the GP package and the registry; must not import the data layer, the simulator,
online prediction, reporting or the experiment. ``tcp.model.GatedModel`` and the format names stay
importable from here.
"""

from tcp.model.gated import FORMAT, FORMAT_NAME, FORMAT_VERSION, GatedModel

__all__ = ["FORMAT", "FORMAT_NAME", "FORMAT_VERSION", "GatedModel"]
