# Run logs recorded by a robot (or written by `tcp simulate`): data.paths=[/path/to/run_a,/path/to/runs]
source: folder
paths: []
