"""What ``nox -s mutation`` mutates, and against which tests: one :class:`Target` per module
(or per part of one, like ``RAIL.train``), as data. :mod:`benchmark.measure.mutation_report`
runs them and writes the report; a module joins the audit by a line here."""

from __future__ import annotations

import dataclasses
import fnmatch


@dataclasses.dataclass(frozen=True)
class Target:
    """One module, the tests that should kill its mutants, and which of its functions."""

    name: str
    """Short name (``core/replay``), also the scratch directory's (``core-replay``)."""
    path: str
    """The module's file, relative to the repository root."""
    tests: tuple[str, ...]
    """Test files run against each mutant (those covering the mutated function)."""
    functions: tuple[str, ...] = ()
    """Globs of mutmut's mangled function names to mutate (``x_gae*``, ``xǁClassǁ*``);
    empty: every function of the module."""
    exclude: tuple[str, ...] = ()
    """Globs of mangled function names left out of the counts (out of scope: mutmut still
    makes their mutants, which cost nothing while no selected test runs them)."""
    scope: str = "the whole module"
    """What of the module is mutated, as the report says it."""
    deselect: tuple[str, ...] = ()
    """Tests of those files left out (pytest node ids): slow ones that reach the module
    only through a whole pipeline, run once per mutant otherwise (the scope says which)."""
    part: str = ""
    """For a second target of a file another target already lists (its ``functions``
    disjoint from the other's): what it mutates (``RAIL.train``). Its results and
    equivalences are then keyed ``path::part`` (:attr:`key`); its staleness is the file's."""
    copies: tuple[str, ...] = ()
    """Top-level folders besides benchmark/ and tests/ that its tests read (``ablations``),
    copied into the scratch copy too."""

    @property
    def key(self) -> str:
        """Its entry's key in the results and the equivalence list: the path, or
        ``path::part`` for a second target of one file."""
        return f"{self.path}::{self.part}" if self.part else self.path

    @property
    def dotted(self) -> str:
        return self.path.removesuffix(".py").replace("/", ".")

    @property
    def slug(self) -> str:
        return self.name.replace("/", "-")

    def selects(self, mutant: str) -> bool:
        """Whether a mutant name (``benchmark.core.replay.x_f__mutmut_3``) is in scope."""
        function = mutant.removeprefix(self.dotted + ".").rpartition("__mutmut_")[0]
        if any(fnmatch.fnmatchcase(function, glob) for glob in self.exclude):
            return False
        return not self.functions or any(fnmatch.fnmatchcase(function, glob)
                                         for glob in self.functions)


TESTS = "tests/benchmark/"
STUDY_TESTS = "tests/study/"
RESUME = TESTS + "test_resume_every_method.py::test_a_resumed_run_is_bit_identical_to_the_" \
    "uninterrupted_run"
"""The resume property, one parametrised test per method (``RESUME + "[rail]"``): a short
run on Reach (500 env steps) trained uninterrupted and as a killed-and-resumed chain."""
PINNED = TESTS + "test_pinned_runs.py::test_a_short_run_reproduces_its_pinned_numbers"
"""The same short runs held to committed numbers (``PINNED + "[rail]"``): a mutant that
changes the uninterrupted and the resumed run alike passes the resume property, not this."""
WHOLE_PAPER = (TESTS + "test_paper.py::test_same_results_give_byte_identical_outputs",
               TESTS + "test_paper.py::test_cli_paper_and_leaderboard")
"""The two tests of test_paper.py that write the whole paper (a minute each)."""
SEARCH_SPACE = ("x_search_space", "xǁ*ǁsearch_space")
"""A method's Optuna search space is tuning's, tested by tests/benchmark/test_tune.py."""
NOT_TUNING = "all but search_space (tuning's: test_tune.py)"
HALVING_PROCESSES = (
    TESTS + "test_tune_halving.py::test_a_search_killed_by_sigkill_continues_each_run_from_"
    "its_checkpoint",
    TESTS + "test_tune_halving.py::test_a_methods_sampler_seed_is_the_same_in_every_process")
"""The two tests of test_tune_halving.py that start other Python processes (a search
killed by SIGKILL, 23 s; a sampler drawn under two hash salts, 8 s): run once per surviving
mutant they would make a module's run hours long, so each behaviour they check also has an
in-process test that the mutation run does select (:data:`HALVING_IN_PROCESS`)."""
HALVING_IN_PROCESS = (TESTS + "test_tune_halving_sampling.py",
                      TESTS + "test_tune_halving_resume.py")
"""Their in-process counterparts: the pinned sampler seeds and first draws, the draws a
function of (protocol, method) only; a search killed mid-run (between an evaluation and its
checkpoint) continuing each run from its checkpoint to the unbroken search's curves and
state, through the default trainer (``train_run`` a stand-in with its contract)."""
REUSE_TESTS = (
    STUDY_TESTS + "test_reuse_key.py", STUDY_TESTS + "test_reuse_report.py",
    *(STUDY_TESTS + "test_study.py::" + name for name in (
        "test_a_new_study_directory_reuses_the_committed_runs_read_only",
        "test_adopted_runs_are_not_trained_again",
        "test_a_run_whose_override_equals_the_default_is_adopted",
        "test_runs_from_uncommitted_code_are_not_adopted_and_status_names_them")))
"""The runner's reuse key against the tests of reuse: test_reuse_key.py (run directories
written by hand, in process), test_reuse_report.py and the adoption tests of test_study.py.
The rest of test_study.py and test_policies.py (runs trained in worker processes, 5 s to
2 min each) reach the key only through run_study's count of copies, which none of them
checks, or (test_policies.py's ``--with-policies`` adoption, 15 s) check what
test_reuse_key.py checks in process; run once per surviving mutant they made the run
hours long."""
TUNE_STUDY_TESTS = (
    TESTS + "test_tune_study.py", TESTS + "test_tune_study_edges.py",
    TESTS + "test_tune_state.py",
    *(TESTS + "test_tune_workers.py::" + name for name in (
        "test_the_protocol_derives_each_method_budget_from_its_grid",
        "test_only_the_schema_race_is_retried",
        "test_run_auc_is_the_metric_and_grows_to_it_as_the_run_trains")))
"""The tuning study's module against test_tune_study.py and test_tune_study_edges.py (a
stand-in objective, in process), test_tune_state.py and the fast tests of
test_tune_workers.py. Its other tests start worker processes (two workers on one study, a
worker killed mid-trial, four processes opening one new database: 1 to 2 min each, on
SQLite and on PostgreSQL) or train real trials in process (the time limit, the report: 8
to 35 s each); run once per surviving mutant they made the run hours long. The two new
files check in process what those check of this module: the trial count held by a shared
study, the surplus trial, the reference enqueued once, a dead worker's trial failed and
retried (on this host, and by heartbeat), the schema race retried, the tuned file's
record and its rewrite."""
HALVING_SCOPE = ("the whole module; of test_tune_halving.py all but the two tests that start "
                 "other processes (SIGKILL and resume, hash salts)")
TUNE_TRAINING = tuple(TESTS + "test_tune.py::" + name for name in (
    "test_a_study_writes_the_best_params_and_a_rerun_continues_it",
    "test_a_resumed_study_samples_what_an_unbroken_one_does",
    "test_the_command_line_runs_a_study"))
"""The three tests of test_tune.py that train whole tiny studies (17, 10 and 5 s): run once
per surviving mutant of tune/output or tune/search they would make each run hours long.
What they check of those modules is also checked in-process without training:
test_tune_output.py (the tuned TOML, the importances and their plot, a rerun rewriting
nothing: write_tuned on hand-made studies), test_tune_search.py (a trial's value,
intermediate values, attributes and run directories: the study's objective on a stub
method's scripted curves)."""
TARGETS: tuple[Target, ...] = (
    Target("core/replay", "benchmark/core/replay.py", (TESTS + "test_replay.py",)),
    Target("core/ddpg", "benchmark/core/ddpg.py", (TESTS + "test_ddpg.py",)),
    Target("core/discriminator", "benchmark/core/discriminator.py",
           (TESTS + "test_discriminator.py",)),
    Target("core/normalizer", "benchmark/core/normalizer.py", (TESTS + "test_normalizer.py",)),
    Target("report/stats", "benchmark/report/stats.py", (TESTS + "test_stats.py",)),
    Target("methods/rail", "benchmark/methods/rail.py", (TESTS + "test_rail.py",),
           functions=("x_[!s_]*", "x_smoothed_success", "x_scheduled_weight",
                      "x_source_split_outputs", "xǁRAILConfigǁ*", "xǁRAILLearnerǁ*",
                      "xǁVariableRewardScheduleǁ*", "xǁRAILǁdefault_config"),
           scope="all but RAIL.train (the loop: the learning and study tests), "
                 "search_space (tuning's: test_tune.py) and _variant (run at import)"),
    Target("methods/bc", "benchmark/methods/bc.py", (TESTS + "test_bc.py",),
           exclude=SEARCH_SPACE, scope=NOT_TUNING),
    Target("methods/ddpg_her_bc", "benchmark/methods/ddpg_her_bc.py",
           (TESTS + "test_ddpg_her_bc.py",), exclude=(*SEARCH_SPACE, "xǁDDPGHERBCǁtrain"),
           scope="all but DDPGHERBC.train (the loop: the learning and study tests) and "
                 "search_space (tuning's: test_tune.py)"),
    Target("core/onpolicy", "benchmark/core/onpolicy.py",
           (TESTS + "test_gae.py", TESTS + "test_gail_reward.py"),
           scope="the whole module (GAIL's GAE and PPO losses)"),
    Target("methods/gail", "benchmark/methods/gail.py",
           (TESTS + "test_gae.py", TESTS + "test_gail_reward.py"),
           functions=("x_rollout_advantages", "x_standardize", "x_explained_variance"),
           scope="the reward and GAE path: rollout_advantages, standardize, "
                 "explained_variance"),
    Target("report/claims", "benchmark/report/claims.py",
           (TESTS + "test_claims_rules.py", TESTS + "test_claims_qbound.py",
            TESTS + "test_paper.py"),
           deselect=WHOLE_PAPER,
           scope="the whole module; of test_paper.py all but the two tests that write the "
                 "whole paper (a minute each)"),
    Target("report/metrics", "benchmark/report/metrics.py", (TESTS + "test_metrics.py",)),
    Target("report/crosscheck", "benchmark/report/crosscheck.py",
           (TESTS + "test_crosscheck.py",),
           scope="the whole module (our tasks v Fetch: the cells, the verdict rule)"),
    Target("report/tuned", "benchmark/report/tuned.py", (TESTS + "test_tuned_report.py",),
           deselect=(TESTS + "test_tuned_report.py::test_the_spec_plans_exactly_the_compared_"
                     "cells",),
           scope="the whole module (reference v tuned: the cells, the claims on both); of "
                 "its tests all but the spec's (it reads ablations/, not in the scratch "
                 "copy, and checks constants, which mutmut does not mutate)"),
    # --- issue 45, item 5: the scope widened. benchmark/tune/__init__.py and __main__.py
    # hold no function (nothing to mutate); the runner's reuse key and the two train loops
    # are parts of files whose other functions are tested elsewhere (or not in scope).
    Target("report/leaderboard", "benchmark/report/leaderboard.py",
           (TESTS + "test_leaderboard_table.py", TESTS + "test_report_intervals.py",
            TESTS + "test_paper.py"), deselect=WHOLE_PAPER,
           scope="the whole module (the ranking, its protocol, the printed intervals); of "
                 "test_paper.py all but the two tests that write the whole paper"),
    Target("tune/protocol", "benchmark/tune/protocol.py",
           (TESTS + "test_tune_halving.py", TESTS + "test_tuning_specs.py",
            TESTS + "test_tune_report_code.py", TESTS + "test_tune_protocol_file.py",
            TESTS + "test_tune_protocol_workers.py", TESTS + "test_tune_protocol_edges.py",
            *HALVING_IN_PROCESS),
           copies=("ablations",),
           deselect=HALVING_PROCESSES,
           scope="the whole module (the tuning protocol file: fields, checks, digest; the "
                 "worker loop, its deadline and price, on stand-in studies); of "
                 "test_tune_halving.py all but the two tests that start other processes"),
    Target("tune/search", "benchmark/tune/search.py",
           (TESTS + "test_tune.py", TESTS + "test_tune_objectives.py",
            TESTS + "test_tune_search.py", TESTS + "test_tune_search_trial_runs.py",
            TESTS + "test_tune_search_edges.py"),
           scope="the whole module (objectives, pruner steps, trials); of test_tune.py all "
                 "but the three tests that train whole studies (test_tune_search.py checks "
                 "their trials on a stub method); the multi-worker tests "
                 "(test_tune_workers.py, PostgreSQL) are left to tune/study",
           deselect=TUNE_TRAINING),
    Target("tune/study", "benchmark/tune/study.py", TUNE_STUDY_TESTS,
           copies=("ablations", "tasks"),
           scope="the whole module (storage, workers, requeue, the tuned file); against "
                 "test_tune_study.py, test_tune_study_edges.py, test_tune_state.py and the "
                 "in-process tests of "
                 "test_tune_workers.py under 3 s (not those that start worker processes or "
                 "train real trials)"),
    Target("tune/state", "benchmark/tune/state.py", (TESTS + "test_tune_state.py",),
           scope="the whole module (the snapshot and restore of a tuning's state)"),
    # ablations/ copied: a mutant that drops a tuned_root writes to the default, the
    # ablations/tuned of whichever ablations package is imported (the checkout's otherwise).
    Target("tune/report", "benchmark/tune/report.py",
           (TESTS + "test_tune_report_code.py", TESTS + "test_tune_state.py",
            TESTS + "test_tune_report_table.py", TESTS + "test_tune_report_rows.py",
            TESTS + "test_tune_report_outputs.py"), copies=("ablations",),
           scope="the whole module (the record's table, core-hours, unfinished trials, the "
                 "tuned files, their transfers, the history figure); test_tune_workers.py, "
                 "whose tests start worker processes (10 min together, per surviving "
                 "mutant), is left to tune/study: test_tune_report_table.py, "
                 "test_tune_report_rows.py and test_tune_report_outputs.py check the "
                 "report of hand-made studies"),
    Target("tune/output", "benchmark/tune/output.py",
           (TESTS + "test_tune.py", TESTS + "test_tuning_specs.py",
            TESTS + "test_tune_output.py", TESTS + "test_tune_output_fixed_choices.py",
            TESTS + "test_tune_output_under_user_rc.py"),
           copies=("ablations",), deselect=TUNE_TRAINING,
           scope="the whole module (importances, their plot, the rerun rule, the TOML "
                 "writer); of test_tune.py all but the three tests that train whole studies "
                 "(test_tune_output.py checks their files on hand-made studies)"),
    Target("tune/halving", "benchmark/tune/halving.py",
           (TESTS + "test_tune_halving.py", *HALVING_IN_PROCESS,
            TESTS + "test_tune_halving_protocol_file.py", TESTS + "test_tune_halving_plan.py"),
           copies=("ablations",), deselect=HALVING_PROCESSES, scope=HALVING_SCOPE),
    Target("tune/halving_search", "benchmark/tune/halving_search.py",
           (TESTS + "test_tune_halving.py", *HALVING_IN_PROCESS,
            TESTS + "test_halving_search_bookkeeping.py",
            TESTS + "test_halving_search_train_to.py", TESTS + "test_tune_halving_carry.py",
            TESTS + "test_halving_search_carry_edges.py"),
           copies=("ablations",), deselect=HALVING_PROCESSES, scope=HALVING_SCOPE),
    Target("tune/halving_carry", "benchmark/tune/halving_carry.py",
           (TESTS + "test_tune_halving_carry.py",), copies=("ablations",),
           scope="the whole module (the snapshot of a search, stopping in time); the "
                 "carried-curve check it documents lives in halving_search"),
    Target("tune/halving_report", "benchmark/tune/halving_report.py",
           (TESTS + "test_tune_halving.py", *HALVING_IN_PROCESS,
            TESTS + "test_tune_halving_report_text.py",
            TESTS + "test_tune_halving_report_offline.py"), copies=("ablations",),
           deselect=HALVING_PROCESSES, scope=HALVING_SCOPE),
    Target("run/spec", "benchmark/run/spec.py",
           (TESTS + "test_runs.py", TESTS + "test_checkpoints.py",
            TESTS + "test_run_identity.py"),
           scope="the whole module (a run's identity: its id, identity config, digest)"),
    Target("run/checkpoint", "benchmark/run/checkpoint.py",
           (TESTS + "test_checkpoint_file.py", TESTS + "test_checkpoints.py",
            TESTS + "test_runs.py",
            *(f"{RESUME}[{name}]" for name in ("ddpg-her", "rail", "gail"))),
           deselect=(TESTS + "test_checkpoints.py::test_no_checkpoint_is_read_by_a_full_"
                     "unpickle",),
           scope="the whole module; the resume property on one method per family "
                 "(ddpg-her, rail, gail: 500 env steps each); of test_checkpoints.py all but "
                 "the scan of the sources for unsafe loads (it reads the text, and mutmut's "
                 "copy holds every mutant's, so the unmutated run fails it)"),
    Target("run/train", "benchmark/run/train.py",
           (TESTS + "test_run_train.py", TESTS + "test_run_train_checks.py",
            TESTS + "test_runs.py", TESTS + "test_checkpoints.py",
            *(TESTS + "test_policies.py::" + name for name in (
                "test_a_resumed_run_keeps_each_policy_once",
                "test_the_progress_file_moves_between_evaluations"))),
           scope="the whole module (train_run: run record, curve, status, progress file, kept "
                 "policies, the bar; its resume path: segments, the resume line, the records "
                 "and policies after the checkpoint replaced; the code-committed check; demos "
                 "loading) through a stub method that scripts the recorder's calls "
                 "(test_run_train.py), and real ddpg-her runs: test_runs.py, "
                 "test_checkpoints.py and two of test_policies.py (its others render videos "
                 "or train several methods, a minute each); the resume property "
                 "(test_resume_every_method.py) trains through method.train, never "
                 "train_run, so it is not selected"),
    Target("run/directory", "benchmark/run/directory.py",
           (TESTS + "test_runs.py", TESTS + "test_run_directory.py"),
           scope="the whole module (a run directory's files: run record, curve, status, "
                 "progress, stale temp files; run folders, policy labels, the default "
                 "folder)"),
    Target("study/runner.reuse", "benchmark/study/runner.py", REUSE_TESTS,
           functions=("x_equivalence_key", "x_adopt_from", "x_adopt_runs", "x_is_copy",
                      "x_copied_runs", "xǁAdoptionǁ*"),
           part="reuse", copies=("tasks", "ablations"),
           scope="the reuse key: equivalence_key, adopt_from/adopt_runs (Adoption), is_copy, "
                 "copied_runs; against test_reuse_key.py, test_reuse_report.py and the "
                 "adoption tests of test_study.py (not its other runner tests nor "
                 "test_policies.py, which train runs in worker processes and check no "
                 "copy)"),
    Target("methods/rail.train", "benchmark/methods/rail.py",
           (*(f"{test}[{name}]" for test in (RESUME, PINNED)
              for name in ("rail", "rail-no-disc")),
            *(TESTS + "test_rail.py::" + name for name in (
                "test_no_disc_trains_no_discriminator",
                "test_a_config_contradicting_the_method_name_is_refused",
                "test_rail_without_demonstrations_is_refused"))),
           functions=("xǁRAILǁtrain",), part="RAIL.train",
           scope="RAIL.train (the loop) through short deterministic runs: the resume "
                 "property and the pinned numbers of rail and rail-no-disc (500 env steps "
                 "on Reach each); its refusals"),
    Target("methods/ddpg_her_bc.train", "benchmark/methods/ddpg_her_bc.py",
           (f"{RESUME}[ddpg-her-bc]", f"{PINNED}[ddpg-her-bc]",
            f"{PINNED}[ddpg-her-bc-demos-as-given]",
            TESTS + "test_ddpg_her_bc.py::test_ddpg_her_bc_without_demonstrations_is_refused"),
           functions=("xǁDDPGHERBCǁtrain",), part="DDPGHERBC.train",
           scope="DDPGHERBC.train (the loop) through short deterministic runs: the resume "
                 "property and the pinned numbers of ddpg-her-bc, with its demonstration "
                 "switches on and off (500 env steps on Reach each); its refusal"),
)
"""The modules, in the order they are tested and reported (a second target of one file has
a ``part``)."""
