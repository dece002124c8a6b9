"""Online prediction: a trained model applied to new images (:mod:`tcp.online.predict`, ``tcp predict``),
costmaps for a planner (:mod:`tcp.online.costmap`), the MLflow pyfunc served model
(:mod:`tcp.online.serving`) and the streaming engine a robot's node runs on (:mod:`tcp.online.stream`).

May import the model, the data readers, the stages and the registry. Knows MLflow only through the URI
resolver at the bottom (:mod:`tcp.core.uri`) and in :mod:`tcp.online.serving`, the served model itself; must
not import reporting (tracking, figures, compare), the simulator or the experiment.
"""
