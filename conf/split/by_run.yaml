# Whole runs held out (tcp.core.schema.ByRunSplitConfig): test_runs: null (run names; null or []: the last run)
#   folds: 1 (k > 1: k folds of runs; all: leave one run out; test_runs must then stay null)
#   repeats: 1 (by_run has no seed), validation_folds: 0 (or >= 2: inner folds of runs)
defaults:
  - /schema/split/by_run@_here_
