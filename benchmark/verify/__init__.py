"""The old path of the reproduction check's command line: ``python -m benchmark.verify``
(the committed audits in ``results/audit/`` name it) runs
:mod:`benchmark.measure.reproduction`, as ``railbench verify`` does. Nothing else is here."""
