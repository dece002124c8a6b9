# MLflow 3 tracking. uri null -> sqlite:///<absolute cwd>/outputs/mlflow.db. For a team, point it at an
# `mlflow server`: tracking.uri=http://host:5000
enabled: true
uri: null
experiment: tcp
run_name: null
