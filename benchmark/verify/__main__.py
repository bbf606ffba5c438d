"""``python -m benchmark.verify``: :func:`benchmark.measure.reproduction.main`."""

from benchmark.measure.reproduction import main

raise SystemExit(main(prog="python -m benchmark.verify"))
