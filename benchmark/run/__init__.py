"""One training run in its directory: ``spec`` (:class:`~benchmark.run.spec.RunSpec` and the
run id), ``train`` (:func:`~benchmark.run.train.train_run`, resumable), ``directory`` (the
files of a run directory, found and read back), ``checkpoint`` (the data-only checkpoint);
``replay`` (re-evaluating a kept policy), ``video`` and ``showcase`` (rendering them). The
modules import each other by their full names, never this package."""
