"""Robot logs in, samples out: run-log format, pairing, dataset, splits, cache."""
