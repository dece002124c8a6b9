# What the regressors take besides the descriptor's features (tcp.core.schema.FeaturesConfig):
#   speed: false   true: each sample's window speed (m/s, from odometry) is appended as the last feature
#                  column, `speed`, for every model that sees the features (the TNUD classes' GPs, the pooled
#                  no-TNUD GP, the truth-feature reference); the saved model records its training speed range
#                  and then predicts only at a planned speed (tcp predict --speed M/S, Predictor(image, speed=),
#                  a `speed` column in a served request), flagging a speed outside that range as extrapolation
defaults:
  - /schema/features@_here_
