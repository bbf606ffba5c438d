"""Write tests/data/rliable_reference.json: rliable's own numbers on a fixed score matrix.

``tests/benchmark/test_stats.py`` checks ``benchmark.report.stats`` against it: point
estimates exactly (1e-12), bootstrap intervals within Monte-Carlo error (our generator is
not rliable's). rliable 1.2.0 does not import with pandas 3 (the project's pin), so this
script runs in a virtualenv of its own, outside the repository, never in the project's:

    python3.11 -m venv /tmp/rliable-venv
    /tmp/rliable-venv/bin/pip install rliable==1.2.0 'pandas<3'
    /tmp/rliable-venv/bin/python tests/data/make_rliable_reference.py \
        --out tests/data/rliable_reference.json

It takes about 10 minutes on one core (rliable evaluates each resample in Python).

rliable's ``random_state`` argument does not reach its bootstrap (``StratifiedBootstrap``
draws with ``np.random.choice``, NumPy's global RNG), so the script seeds the global RNG
with ``np.random.seed`` before each estimate: that makes this file reproducible, not
rliable. Each interval is computed twice, under two global seeds, and both are stored:
their difference is the Monte-Carlo error of rliable's side at this number of resamples.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import warnings
from importlib import metadata

import numpy as np

SCORE_SEED = 2021
"""Seed of the generator that draws the fixed score matrices."""
RUNS, TASKS = 10, 3
INTERVAL_REPS = 100_000
"""Bootstrap resamples of each interval (rliable's default is 50,000)."""
PROFILE_REPS = 20_000
GLOBAL_SEEDS = (0, 1)
"""np.random.seed before each of the two computations of every interval."""
TAUS = [round(0.1 * k, 1) for k in range(11)]
GAMMAS = (1.0, 0.75)


def score_matrices() -> dict[str, np.ndarray]:
    """Two algorithms, 10 runs x 3 tasks, on the 0.05 grid of a success rate over 20
    episodes, so that ties occur (they matter to the probability of improvement)."""
    rng = np.random.default_rng(SCORE_SEED)
    x = np.round(20 * rng.beta(5.0, 2.0, size=(RUNS, TASKS))) / 20
    y = np.round(20 * rng.beta(3.0, 3.0, size=(RUNS, TASKS))) / 20
    return {"X": x, "Y": y}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # arch's deprecation of random_state
    from rliable import library, metrics

    scores = score_matrices()
    aggregates = {
        "mean": metrics.aggregate_mean,
        "median": metrics.aggregate_median,
        "iqm": metrics.aggregate_iqm,
        **{f"optimality_gap_{gamma}": (lambda s, g=gamma: metrics.aggregate_optimality_gap(
            s, gamma=g)) for gamma in GAMMAS},
    }

    def intervals(score_dict, function, reps):
        runs = []
        for seed in GLOBAL_SEEDS:
            np.random.seed(seed)
            _, estimates = library.get_interval_estimates(score_dict, function, reps=reps)
            runs.append({key: np.asarray(value).tolist() for key, value in estimates.items()})
        return runs

    point: dict[str, dict[str, float]] = {}
    interval: dict[str, dict[str, list]] = {}
    for name, aggregate in aggregates.items():
        point[name] = {algo: float(aggregate(matrix)) for algo, matrix in scores.items()}
        runs = intervals(scores, lambda s, a=aggregate: np.array([a(s)]), INTERVAL_REPS)
        interval[name] = {algo: [[run[algo][0][0], run[algo][1][0]] for run in runs]
                          for algo in scores}
    pairs = {"X>Y": (scores["X"], scores["Y"]), "Y>X": (scores["Y"], scores["X"])}
    point["probability_of_improvement"] = {
        key: float(metrics.probability_of_improvement(*pair)) for key, pair in pairs.items()}
    runs = intervals(pairs, lambda x, y: np.array([metrics.probability_of_improvement(x, y)]),
                     INTERVAL_REPS)
    interval["probability_of_improvement"] = {
        key: [[run[key][0][0], run[key][1][0]] for run in runs] for key in pairs}

    profiles, profile_runs = {}, []
    for seed in GLOBAL_SEEDS:
        np.random.seed(seed)
        profiles, bands = library.create_performance_profile(scores, TAUS, reps=PROFILE_REPS)
        profile_runs.append({algo: np.asarray(band).tolist() for algo, band in bands.items()})

    reference = {
        "description": "rliable 1.2.0 on fixed score matrices; written by "
                       "tests/data/make_rliable_reference.py (see its docstring)",
        "command": "/tmp/rliable-venv/bin/python tests/data/make_rliable_reference.py "
                   "--out tests/data/rliable_reference.json",
        "versions": {"python": platform.python_version(),
                     **{name: metadata.version(name)
                        for name in ("rliable", "arch", "numpy", "scipy", "pandas")}},
        "score_seed": SCORE_SEED,
        "scores": {algo: matrix.tolist() for algo, matrix in scores.items()},
        "interval_reps": INTERVAL_REPS,
        "profile_reps": PROFILE_REPS,
        "global_seeds": list(GLOBAL_SEEDS),
        "confidence": 0.95,
        "taus": TAUS,
        "point": point,
        "interval": interval,
        "profile": {algo: np.asarray(values).tolist() for algo, values in profiles.items()},
        "profile_band": profile_runs,
    }
    with open(args.out, "w") as file:
        json.dump(reference, file, indent=1, sort_keys=True)
        file.write("\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
