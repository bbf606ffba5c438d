"""Studies: tasks x methods x demonstration levels x seeds, run once each, resumably.

- ``spec``: a study spec (TOML in ``ablations/``) loaded, validated and expanded into its
  grid of runs;
- ``jobs``: one run of a study (the job a worker gets, its claim, its execution);
- ``executors``: where the jobs run (a local process pool, Ray);
- ``runner``: the study directory, its status, and :func:`run_study`;
- ``pricing``: runs priced at measured speeds (``study status``, ``study run --fit``);
- ``tuned_params``: the tuned-parameter files (``ablations/tuned``) a spec's tuned cells read;
- ``leaderboard_entry``: a method's study under the leaderboard's protocol, planned and run.

The runner's names (and the price's) are re-exported here (``from benchmark.study import
run_study``). The modules of this package import each other by their full names, never
this package, so importing any one of them is free of cycles.
"""

from benchmark.study.jobs import claim_run, is_claimed
from benchmark.study.pricing import RemainingEstimate
from benchmark.study.runner import (
    StudyReport,
    StudyStatus,
    adopt_runs,
    estimate_remaining,
    read_index,
    run_study,
    study_status,
)

__all__ = ["RemainingEstimate", "StudyReport", "StudyStatus", "adopt_runs", "claim_run",
           "estimate_remaining", "is_claimed", "read_index", "run_study", "study_status"]
