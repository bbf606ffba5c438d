"""railbench benchmark: one package per stage of the pipeline, in the order the data flows
(docs/design.md, *Layout*): ``common``, ``demos``, ``core``, ``methods``, ``run``, ``study``,
``report``, ``tune``, ``measure`` and ``cli`` (the ``railbench`` command). Each imports only
the stages before it (``tests/test_imports.py``)."""
