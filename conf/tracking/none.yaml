# No MLflow tracking (tcp.schema.TrackingConfig).
defaults:
  - /schema/tracking@_here_
  - _self_
enabled: false
