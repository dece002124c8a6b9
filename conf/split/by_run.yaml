# Whole runs held out (default: the last run).
kind: by_run
test_runs: []
