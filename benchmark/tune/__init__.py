"""Optuna tuning of a method's hyper-parameters (docs/design.md section 5).

``python -m benchmark.tune --method rail --task Push --demos expert`` (or ``nox -s tune --
...``) runs one Optuna study per (method, task, demo level):

- *Search space.* Declared next to each method: a ``search_space(trial)`` on the registered
  method object (``benchmark/methods/<method>.py``) returning config overrides, i.e. fields
  of the method's config dataclass, as ``RunSpec.config_overrides`` takes them.
- *Trials.* A trial trains one run per tuning seed (``TuneConfig.seeds``, all >=
  ``TUNING_SEED_MIN``, so never a seed of the evaluation studies) with
  ``benchmark.run.train.train_run``, into ``<out>/<study>/trial-<k>/seed<s>``. Its value is
  the mean success rate of the last 3 evaluations of each run, averaged over the seeds
  (``objective_value``). Every method gets the same number of trials and env steps
  (``DEFAULT_TRIALS``, ``DEFAULT_BUDGET_ENV_STEPS``).
- *Pruning.* Each evaluation's success rate is reported to the trial; the intermediate step
  is the evaluation's index within the trial, counted over its seeds in order (the protocol
  is fixed per study, so step k is the same seed and env step in every trial). Optuna's
  ``MedianPruner`` stops a trial whose best success so far is below the median of the
  finished trials at that step; the run stops after that evaluation and the trial is PRUNED.
- *Sampling.* TPE, seeded per trial from ``(sampler_seed, trials so far)``, so a study that
  was interrupted and resumed proposes what an uninterrupted one would (given the same
  history). Workers sharing one study should use different ``sampler_seed``s.
- *Storage.* By default an Optuna journal file ``<out>/<study>/journal.log``; an RDB URL
  (``sqlite:///...``, ``postgresql://...``) lets several machines work on one study
  (with heartbeats: the trials of a dead worker are failed and retried once). The study is
  loaded if it exists: rerunning continues it, and finished trials (complete or pruned)
  count toward ``TuneConfig.trials``. A study is tied to its protocol (budget,
  evaluation, seeds, demonstrations): reopening it under another is refused.
- *Output.* ``ablations/tuned/<task>/<method>[-<level>].toml``: ``[params]`` (the best
  trial's config overrides, what studies pass on as ``config_overrides``) and ``[tuning]``
  (value, trial counts, protocol, storage, parameter importances, provenance); beside it,
  ``...-importance.png`` (Optuna's PED-ANOVA importances). ``load_tuned_params``
  (:mod:`benchmark.study.tuned_params`, what study specs read) reads and validates the
  file, and needs no optuna.

A trial whose losses become non-finite (``NonFiniteLossError``) scores 0: a configuration
that diverges on a tuning seed is not one to pick, and TPE learns to avoid the region.

The tuning protocol (``ablations/tuning.toml``, issue 42) is successive halving to the full
budget and a selection on two tuning seeds: ``halving`` (the protocol file, the sampled
configurations, the promotion and adoption rules, the plan and its price),
``halving_search`` (a method's search rung by rung, its resumable state, the tuned file)
and ``halving_report`` (``railbench tune halving-report``). It needs none of the Optuna
study machinery below but the search spaces and a random sampler.

The modules of the one-study tuner and of the superseded single-fidelity protocol
(``ablations/tuning-equal-2026.toml``): ``search`` (``TuneConfig``, the search spaces, the
objective, a trial's runs), ``study`` (the Optuna study: storage, trials, the best trial
written out), ``output`` (importances, their plot, TOML), ``protocol`` (that protocol and
its workers), ``report`` (``railbench tune report``) and ``state`` (``railbench tune
snapshot|restore``). The command line is :mod:`benchmark.cli.tune` (``railbench tune``;
``python -m benchmark.tune`` is its one-study part). The modules import each other by their
full names, never this package.
"""
