"""``python -m benchmark.cli``: the ``railbench`` command."""

from benchmark.cli import main

raise SystemExit(main())
