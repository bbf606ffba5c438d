"""``python -m benchmark.tune``: one tuning study (:func:`benchmark.cli.tune.study_main`;
``railbench tune`` also runs the tuning protocol's commands)."""

from benchmark.cli.tune import study_main

raise SystemExit(study_main())
