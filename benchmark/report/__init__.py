"""Reports: ``results`` (run directories to the results table, ``results.parquet``),
``curves`` (per-run tables and curves from run directories) and the paper's outputs from the
results table: ``stats`` (rliable-style aggregates and stratified-bootstrap
intervals), ``cells`` (finished runs, final success, the grid), ``tables``, ``figures``,
``claims``, ``leaderboard`` (the ranking; joining it: :mod:`benchmark.study.leaderboard_entry`),
and ``paper`` (all of them, for ``railbench paper``)."""
