# MLflow 3 tracking (tcp.core.schema.TrackingConfig: enabled: true, uri: null, experiment: tcp, run_name: null).
# uri null -> sqlite:///<absolute cwd>/outputs/mlflow.db. For a team, point it at an `mlflow server`:
# tracking.uri=http://host:5000
defaults:
  - /schema/tracking@_here_
