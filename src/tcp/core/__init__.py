"""The ground floor: what every other package may import and which imports no other tcp package.

:mod:`tcp.core.errors` (the error types), :mod:`tcp.core.io` (atomic writes, safe names, file locks, CSV),
:mod:`tcp.core.parallel` (worker pools), :mod:`tcp.core.cachekey` (cache keys, the cache root, file digests),
:mod:`tcp.core.uri` (MLflow tracking and artifact URIs), :mod:`tcp.core.contracts` (what two packages must
spell alike: model meta keys, ``predictions.csv`` columns, the objective, interval defaults, run ids, the ROI
combine rule, the split in words), :mod:`tcp.core.jobplace` (where a job runs: launch and output folder, sweep
job), :mod:`tcp.core.plugins` (the stage registry and the one ``instantiate``) and :mod:`tcp.core.schema` (the
schemas of the non-stage config groups).
"""
