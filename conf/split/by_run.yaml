# Whole runs held out (tcp.schema.ByRunSplitConfig): test_runs: [] (run names; empty: the last run)
defaults:
  - /schema/split/by_run@_here_
