"""MLflow tracking: one parent run per Hydra sweep, one child run per job, provenance on every run.

Configuration lives under the job config's ``tracking`` key::

    tracking:
      enabled: true          # false turns every JobRun method into a no-op
      uri: null              # null -> sqlite:///<absolute CWD>/outputs/mlflow.db
      experiment: tcp
      run_name: null         # null -> MLflow's generated name (single run) or <parent>/<job num>

How a sweep is linked (MLflow 3, hydra-core 1.3.8):

* :class:`MlflowSweepCallback`
  (``hydra.callbacks.mlflow._target_: tcp.reporting.tracking.sweep.MlflowSweepCallback``) creates the parent run
  in the sweep's controller process through ``MlflowClient.create_run`` -- so the parent is never
  on the fluent API's active-run stack -- writes its id to
  ``<hydra.sweep.dir>/mlflow_parent_run_id`` (temp file, then ``os.replace``) and exports
  ``TCP_MLFLOW_PARENT_RUN_ID`` in the controller.
* :class:`JobRun`, told it is a sweep job (``place``: :class:`tcp.core.jobplace.JobPlace`, which the Hydra
  app reads from Hydra: :func:`tcp.cli.hydra_place.hydra_place`), reads the id from that file
  (falling back to the environment variable) and starts its run with ``parent_run_id=``, which sets
  the ``mlflow.parentRunId`` tag. ``MLFLOW_RUN_ID`` is never set: MLflow would *resume* that run.
* hydra-core 1.3.8 skips ``on_multirun_end`` when a job fails, so a failing JobRun marks the parent
  FAILED itself, and the callback registers an ``atexit`` safety net that marks a still-RUNNING
  parent FAILED when the controller exits.

Runs of a local SQLite store keep their artifacts beside the database (``<db dir>/mlartifacts/``)
rather than in MLflow's default ``./mlruns`` of whatever the working directory happens to be.

The package's modules: :mod:`~tcp.reporting.tracking.job` (:class:`~tcp.reporting.tracking.job.JobRun`),
:mod:`~tcp.reporting.tracking.sweep` (the parent run: the Hydra callback, and closing what a scheduler's
killed jobs left open), :mod:`~tcp.reporting.tracking.provenance` (code, data, library versions, where a job
ran), :mod:`~tcp.reporting.tracking.params` (configs as params, keys and values within MLflow's limits) and
:mod:`~tcp.reporting.tracking.store` (the store: client, experiments, batches).
"""
