# No MLflow tracking (tcp.core.schema.TrackingConfig).
defaults:
  - /schema/tracking@_here_
  - _self_
enabled: false
