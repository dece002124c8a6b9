# A shared MLflow tracking server (an `mlflow server` with a SQL backend and --serve-artifacts: only the
# server touches the database, artifacts go through it). The URI comes from $MLFLOW_TRACKING_URI, e.g. the
# one `scripts/tracking_server.py start --dir DIR` prints; tracking.uri=http://host:port overrides it.
defaults:
  - /schema/tracking@_here_
uri: ${oc.env:MLFLOW_TRACKING_URI,http://127.0.0.1:5000}
