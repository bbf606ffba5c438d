"""The superseded single-fidelity tuning protocol file (benchmark/tune/protocol.py) held to
exact values: each refusal's message (naming the file and the field), the defaults of the
fields a file may leave out, each method's budget from its grid cell, the digest and record
the committed tuned files carry, the study config of a method, the price and the
search-space table.

The committed tuned files (ablations/tuned/) name their protocol by its digest: a change of
how the digest is computed, or of what the record holds, would orphan them, so both are
checked against those files here, not against a recomputation."""

from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

import pytest

from benchmark.study.tuned_params import DEFAULT_TUNED_ROOT
from benchmark.tune import protocol as tune_protocol
from benchmark.tune.protocol import MethodBudget, ProtocolError
from benchmark.tune.search import TuneConfig

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

GRID = """schema_version = 1
name = "tiny"
tasks = ["Reach", "Push"]
seeds = [0]
budget_env_steps = 1000
demo_levels = ["expert", "poor"]
[evaluation]
every_env_steps = 100
episodes = 2
[methods.ddpg-her]
[methods.ddpg-her-bc]
budget_env_steps = 2000
evaluation = {every_env_steps = 200, episodes = 6}
[methods.rail]
tasks = ["Reach"]
"""

PROTOCOL = """schema_version = 1
task = "Push"
demo_levels = ["expert", "poor"]
seeds = [10000, 10001]
trials = 3
objective = "auc"
budget_fraction = 0.33
grid = "{grid}"
demo_episodes = 7
demo_seed = 3
[evaluation]
episodes = 4
[sampler]
kind = "tpe"
seed = 5
n_startup_trials = 2
multivariate = true
constant_liar = false
[pruner]
kind = "median"
n_startup_trials = 10
warmup_fraction = 0.3
[methods.ddpg-her]
transfer_to = ["Reach"]
base_overrides = {{hidden_sizes = [32, 32]}}
[methods.ddpg-her-bc]
eval_episodes = 9
"""


def _file(tmp_path: Path, text: str | None = None) -> Path:
    """The protocol (``text``: a variant of :data:`PROTOCOL`) over the tiny grid."""
    (tmp_path / "grid.toml").write_text(GRID)
    path = tmp_path / "tuning.toml"
    path.write_text((PROTOCOL if text is None else text).format(grid=tmp_path / "grid.toml"))
    return path


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    assert PROTOCOL.count(old) == 1, old
    return _file(tmp_path, PROTOCOL.replace(old, new))


# ----- what a file gives ----------------------------------------------------------------------
def test_a_protocol_gives_each_method_its_share_of_its_grid_cell(tmp_path: Path) -> None:
    """0.33 of each grid budget in whole evaluation periods: ddpg-her 1000 -> 3.3 periods of
    100 -> 300; ddpg-her-bc (its own cell: 2000, every 200) -> 3.3 periods of 200 -> 600.
    Episodes: the method's own, else the protocol's [evaluation], else the grid's."""
    path = _file(tmp_path)
    protocol = tune_protocol.load_protocol(path)
    assert protocol.path == path
    assert protocol.methods == ("ddpg-her", "ddpg-her-bc")
    assert (protocol.task, protocol.demo_levels, protocol.seeds, protocol.trials) == \
        ("Push", ("expert", "poor"), (10000, 10001), 3)
    assert (protocol.objective, protocol.budget_fraction, protocol.grid) == \
        ("auc", 0.33, str(tmp_path / "grid.toml"))
    assert protocol.budgets == {"ddpg-her": MethodBudget(1000, 300, 100, 4),
                                "ddpg-her-bc": MethodBudget(2000, 600, 200, 9)}
    assert (protocol.demo_episodes, protocol.demo_seed) == (7, 3)
    assert (protocol.sampler_seed, protocol.sampler_startup_trials,
            protocol.sampler_multivariate, protocol.sampler_constant_liar) == (5, 2, True, False)
    assert (protocol.pruner_startup_trials, protocol.pruner_warmup_fraction) == (10, 0.3)
    assert protocol.transfer_to == {"ddpg-her": ("Reach",), "ddpg-her-bc": ()}
    assert protocol.base_overrides == {"ddpg-her": {"hidden_sizes": [32, 32]},
                                       "ddpg-her-bc": {}}
    assert protocol.record() == {
        "file": str(path), "sha256_12": protocol.digest, "trials": 3, "objective": "auc",
        "budget_fraction": 0.33, "grid": str(tmp_path / "grid.toml"),
        "demo_levels": ["expert", "poor"], "seeds": [10000, 10001], "sampler_seed": 5,
        "sampler_startup_trials": 2, "sampler_multivariate": True,
        "sampler_constant_liar": False, "pruner": "median", "pruner_startup_trials": 10,
        "pruner_warmup_fraction": 0.3}


def test_the_fields_a_file_leaves_out_take_their_defaults(tmp_path: Path) -> None:
    """No demo_episodes (100), demo_seed (0), [evaluation] (the grid's episodes),
    transfer_to (none) or base_overrides (none); an integer fraction is a float."""
    text = (PROTOCOL.replace("demo_episodes = 7\n", "").replace("demo_seed = 3\n", "")
            .replace("[evaluation]\nepisodes = 4\n", "").replace("budget_fraction = 0.33",
                                                                  "budget_fraction = 1")
            .replace('transfer_to = ["Reach"]\n', "")
            .replace("base_overrides = {{hidden_sizes = [32, 32]}}\n", "")
            .replace("eval_episodes = 9\n", ""))
    protocol = tune_protocol.load_protocol(_file(tmp_path, text))
    assert (protocol.demo_episodes, protocol.demo_seed) == (100, 0)
    assert protocol.budget_fraction == 1.0 and type(protocol.budget_fraction) is float
    assert protocol.budgets == {"ddpg-her": MethodBudget(1000, 1000, 100, 2),
                                "ddpg-her-bc": MethodBudget(2000, 2000, 200, 6)}
    assert protocol.transfer_to == {"ddpg-her": (), "ddpg-her-bc": ()}
    assert protocol.base_overrides == {"ddpg-her": {}, "ddpg-her-bc": {}}


def test_the_edges_of_the_ranges_are_accepted(tmp_path: Path) -> None:
    """One trial, warm-up 0 or 1, and the seed floor itself are valid."""
    one = tune_protocol.load_protocol(_variant(tmp_path, "trials = 3", "trials = 1"))
    assert one.trials == 1
    for warmup in ("0.0", "1.0", "1"):
        protocol = tune_protocol.load_protocol(
            _variant(tmp_path, "warmup_fraction = 0.3", f"warmup_fraction = {warmup}"))
        assert protocol.pruner_warmup_fraction == float(warmup)
    floor = tune_protocol.load_protocol(
        _variant(tmp_path, "seeds = [10000, 10001]", "seeds = [10000]"))
    assert floor.seeds == (10000,)


def test_the_digest_is_of_the_settings_not_the_text(tmp_path: Path) -> None:
    """Comments and key order do not count; a setting does."""
    base = tune_protocol.load_protocol(_file(tmp_path)).digest
    assert len(base) == 12 and int(base, 16) >= 0
    reordered = PROTOCOL.replace("demo_episodes = 7\ndemo_seed = 3\n",
                                 "demo_seed = 3  # a comment\n# another\ndemo_episodes = 7\n")
    assert tune_protocol.load_protocol(_file(tmp_path, reordered)).digest == base
    changed = tune_protocol.load_protocol(_file(tmp_path, PROTOCOL.replace(
        "demo_seed = 3", "demo_seed = 4"))).digest
    assert changed != base


def test_the_committed_protocol_is_the_one_the_committed_tuned_files_record() -> None:
    """ablations/tuning-equal-2026.toml (renamed from ablations/tuning.toml) digests to the
    sha256 every committed tuned file names, and its record is theirs but for the name."""
    protocol = tune_protocol.load_protocol()
    assert protocol.path == Path("ablations/tuning-equal-2026.toml")
    assert protocol.digest == "5b9f028cf85b"
    files = sorted(Path("ablations/tuned").glob("*/*.toml"))
    assert [f"{p.parent.name}/{p.name}" for p in files] == [
        "PickAndPlace/ddpg-her-bc.toml", "PickAndPlace/rail.toml", "Push/bc.toml",
        "Push/ddpg-her-bc.toml", "Push/gail.toml", "Push/rail.toml"]
    for path in files:
        recorded = tomllib.loads(path.read_text())["tuning"]["protocol"]
        assert recorded == {**protocol.record(), "file": "ablations/tuning.toml"}, path
    assert protocol.budgets["bc"] == MethodBudget(0, 0, 5000, 100)
    assert protocol.budgets["gail"] == MethodBudget(4_000_000, 1_000_000, 25_000, 10)


# ----- the refusals -------------------------------------------------------------------------
@pytest.mark.parametrize(("old", "new", "message"), [
    ("schema_version = 1", "schema_version = 2", ": schema_version: expected 1; got 2"),
    ("schema_version = 1", "", ": schema_version: expected 1; got None"),
    ('task = "Push"', "", ".task: missing (required)"),
    ('task = "Push"', "task = 1", ".task: expected str; got 1"),
    ('demo_levels = ["expert", "poor"]', 'demo_levels = "expert"',
     ".demo_levels: expected list; got 'expert'"),
    ("seeds = [10000, 10001]", "seeds = []",
     ".seeds: expected integers >= 10000 (never an evaluation seed); got []"),
    ("seeds = [10000, 10001]", "seeds = [9999]",
     ".seeds: expected integers >= 10000 (never an evaluation seed); got [9999]"),
    ("seeds = [10000, 10001]", "seeds = [10000, true]",
     ".seeds: expected integers >= 10000 (never an evaluation seed); got [10000, True]"),
    ("seeds = [10000, 10001]", 'seeds = [10000, "10001"]',
     ".seeds: expected integers >= 10000 (never an evaluation seed); got [10000, '10001']"),
    ("trials = 3", "trials = 0", ".trials: must be >= 1; got 0"),
    ("trials = 3", "trials = true", ".trials: expected int; got True"),
    ("trials = 3", "trials = 3.0", ".trials: expected int; got 3.0"),
    ('objective = "auc"', 'objective = "best"',
     ".objective: expected one of ['auc', 'last_evaluations']; got 'best'"),
    ("budget_fraction = 0.33", "budget_fraction = 0", ".budget_fraction: must be in (0, 1]; "
     "got 0.0"),
    ("budget_fraction = 0.33", "budget_fraction = 1.5", ".budget_fraction: must be in (0, 1]; "
     "got 1.5"),
    ("budget_fraction = 0.33", "budget_fraction = true",
     ".budget_fraction: expected int or float; got True"),
    ("budget_fraction = 0.33", 'budget_fraction = "1"',
     ".budget_fraction: expected int or float; got '1'"),
    ('grid = "{grid}"', "grid = 3", ".grid: expected str; got 3"),
    ('kind = "tpe"', 'kind = "random"', ".sampler.kind: only 'tpe' is supported"),
    ('kind = "tpe"', "", ".sampler.kind: missing (required)"),
    ("seed = 5\n", "", ".sampler.seed: missing (required)"),
    ("n_startup_trials = 2", "", ".sampler.n_startup_trials: missing (required)"),
    ("multivariate = true", "multivariate = 1", ".sampler.multivariate: expected bool; got 1"),
    ("constant_liar = false", "", ".sampler.constant_liar: missing (required)"),
    ('kind = "median"', 'kind = "hyperband"', ".pruner.kind: only 'median' is supported"),
    ("n_startup_trials = 10", "", ".pruner.n_startup_trials: missing (required)"),
    ("warmup_fraction = 0.3", "warmup_fraction = 1.5",
     ".pruner.warmup_fraction: must be in [0, 1]; got 1.5"),
    ("warmup_fraction = 0.3", "warmup_fraction = -0.5",
     ".pruner.warmup_fraction: must be in [0, 1]; got -0.5"),
    ("warmup_fraction = 0.3", "", ".pruner.warmup_fraction: missing (required)"),
    ("[evaluation]\nepisodes = 4", "evaluation = 4", ".evaluation: expected dict; got 4"),
    ("[evaluation]\nepisodes = 4", "[evaluation]\nepisodes = 4.5",
     ".evaluation.episodes: expected int; got 4.5"),
    ("eval_episodes = 9", "eval_episodes = true",
     ".methods.ddpg-her-bc.eval_episodes: expected int; got True"),
    ('transfer_to = ["Reach"]', 'transfer_to = "Reach"',
     ".methods.ddpg-her.transfer_to: expected list; got 'Reach'"),
    ("base_overrides = {{hidden_sizes = [32, 32]}}", "base_overrides = 1",
     ".methods.ddpg-her.base_overrides: expected dict; got 1"),
    ("demo_seed = 3", 'demo_seed = "3"', ".demo_seed: expected int; got '3'"),
    ("demo_episodes = 7", "demo_episodes = 7.0", ".demo_episodes: expected int; got 7.0"),
])
def test_bad_fields_are_refused_naming_the_file_and_field(tmp_path: Path, old: str, new: str,
                                                          message: str) -> None:
    path = _variant(tmp_path, old, new)
    with pytest.raises(ProtocolError) as error:
        tune_protocol.load_protocol(path)
    assert str(error.value) == f"{path}{message}"


@pytest.mark.parametrize(("methods", "task", "message"), [
    ("", "Push", ".methods: missing (required)"),
    ("[methods]\n", "Push", ".methods: expected a table of method names"),
    ("[methods]\nddpg-her = 1\n", "Push", ".methods.ddpg-her: expected a table"),
    ("[methods.ddpg-her]\n[methods.no-such]\n", "Push",
     ".methods.no-such: unknown method 'no-such'"),
    ("[methods.gail]\n", "Push", ": methods.gail: not a method of grid '{grid}'"),
    ("[methods.rail]\n", "Push", ": methods.rail: grid '{grid}' does not run it on Push"),
    ("[methods.ddpg-her]\n", "PickAndPlace",
     ": methods.ddpg-her: grid '{grid}' does not run it on PickAndPlace"),
])
def test_bad_methods_are_refused_naming_the_file_and_method(tmp_path: Path, methods: str,
                                                            task: str, message: str) -> None:
    head = PROTOCOL.split("[methods.ddpg-her]")[0].replace('task = "Push"', f'task = "{task}"')
    path = _file(tmp_path, head + methods)
    with pytest.raises(ProtocolError) as error:
        tune_protocol.load_protocol(path)
    text = str(error.value)
    expected = f"{path}{message.replace('{grid}', str(tmp_path / 'grid.toml'))}"
    assert text.startswith(expected), text
    if "unknown method" not in message:
        assert text == expected


def test_a_config_the_study_refuses_is_refused_naming_the_file(tmp_path: Path) -> None:
    """Distinct seeds are the study config's check: the protocol passes its message on."""
    path = _variant(tmp_path, "seeds = [10000, 10001]", "seeds = [10000, 10000]")
    with pytest.raises(ProtocolError) as error:
        tune_protocol.load_protocol(path)
    assert str(error.value) == (f"{path}: config field 'seeds': need distinct seeds; got "
                                "[10000, 10000]")


def test_a_missing_or_unreadable_file_is_refused_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "none.toml"
    with pytest.raises(ProtocolError) as error:
        tune_protocol.load_protocol(missing)
    assert str(error.value) == f"{missing}: no such tuning protocol file"
    broken = tmp_path / "broken.toml"
    broken.write_text("trials = \n")
    with pytest.raises(ProtocolError) as error:
        tune_protocol.load_protocol(broken)
    assert str(error.value) == f"{broken}: not valid TOML (Invalid value (at line 1, column 10))"
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff")
    with pytest.raises(ProtocolError) as error:
        tune_protocol.load_protocol(binary)
    assert str(error.value) == (f"{binary}: not valid TOML ('utf-8' codec can't decode byte "
                                "0xff in position 0: invalid start byte)")


def test_protocol_field_names_each_kind_it_expects() -> None:
    where = "p.toml.x"
    assert tune_protocol.protocol_field({"a": 1}, "a", int, where) == 1
    assert tune_protocol.protocol_field({"a": True}, "a", bool, where) is True
    assert tune_protocol.protocol_field({}, "a", int, where, 5) == 5
    assert tune_protocol.protocol_field({}, "a", int, where, None) is None
    with pytest.raises(ProtocolError) as error:
        tune_protocol.protocol_field({"a": True}, "a", (int, float), where)
    assert str(error.value) == "p.toml.x.a: expected int or float; got True"
    with pytest.raises(ProtocolError) as error:
        tune_protocol.protocol_field({"a": "b"}, "a", (int, float, list), where)
    assert str(error.value) == "p.toml.x.a: expected int or float or list; got 'b'"


# ----- a method's study, the price, the table ------------------------------------------------
def test_a_methods_study_config_follows_the_protocol_and_the_worker(tmp_path: Path) -> None:
    """ddpg-her-bc: 2 levels x 2 seeds = 4 runs of 600 env steps (evaluations at 0, 200,
    400, 600: 4 each), warm-up int(0.3 x 16) = 4; worker 2 samples with seed 5 + 2.
    ddpg-her learns without demonstrations: 2 runs of 300 (4 evaluations), int(2.4) = 2."""
    protocol = tune_protocol.load_protocol(_file(tmp_path))
    config = tune_protocol.tune_config(protocol, "ddpg-her-bc", storage="sqlite:///t.db",
                                       out_dir="o", tuned_root="t", worker=2,
                                       heartbeat_interval_s=7, heartbeat_grace_s=30)
    assert config == TuneConfig(
        method="ddpg-her-bc", task="Push", demo_levels=("expert", "poor"), trials=3,
        budget_env_steps=600, eval_every_env_steps=200, eval_episodes=9,
        seeds=(10000, 10001), demo_episodes=7, demo_seed=3, base_overrides={},
        objective="auc", storage="sqlite:///t.db", study_name="ddpg-her-bc-Push",
        out_dir=Path("o"), tuned_root=Path("t"), sampler_seed=7, sampler_startup_trials=2,
        sampler_multivariate=True, sampler_constant_liar=False, pruner_startup_trials=10,
        pruner_warmup_evaluations=4, enqueue_reference=True, heartbeat_interval_s=7,
        heartbeat_grace_s=30)
    default = tune_protocol.tune_config(protocol, "ddpg-her")
    assert default == TuneConfig(
        method="ddpg-her", task="Push", demo_levels=(), trials=3, budget_env_steps=300,
        eval_every_env_steps=100, eval_episodes=4, seeds=(10000, 10001), demo_episodes=7,
        demo_seed=3, base_overrides={"hidden_sizes": [32, 32]}, objective="auc",
        storage=None, study_name="ddpg-her-Push", out_dir=Path("runs/tuning"),
        tuned_root=Path(DEFAULT_TUNED_ROOT), sampler_seed=5, sampler_startup_trials=2,
        sampler_multivariate=True, sampler_constant_liar=False, pruner_startup_trials=10,
        pruner_warmup_evaluations=2, enqueue_reference=True, heartbeat_interval_s=60,
        heartbeat_grace_s=300)


def test_the_price_is_trials_by_runs_by_budget_over_speed() -> None:
    """The committed protocol's PRICE comment: 8 trials x 2 runs; rail 50k env steps at 45
    per second, ddpg-her-bc at 51.5, gail 1M at 563; bc 30 s per (offline) run."""
    protocol = tune_protocol.load_protocol()
    hours = tune_protocol.price(protocol, {"rail": 45.0, "ddpg-her-bc": 51.5, "gail": 563.0},
                                30.0)
    assert hours == pytest.approx({"rail": 16 * 50_000 / 45 / 3600,
                                   "ddpg-her-bc": 16 * 50_000 / 51.5 / 3600,
                                   "gail": 16 * 1_000_000 / 563 / 3600, "bc": 16 * 30 / 3600},
                                  rel=1e-12)
    assert {m: round(h, 1) for m, h in hours.items()} == {"rail": 4.9, "ddpg-her-bc": 4.3,
                                                          "gail": 7.9, "bc": 0.1}


def test_the_search_space_table_lists_every_parameter(tmp_path: Path) -> None:
    text = PROTOCOL.split("[methods.ddpg-her]")[0] + "[methods.ddpg-her-bc]\n"
    path = _file(tmp_path, text)
    table = tune_protocol.search_space_table(tune_protocol.load_protocol(path))
    assert table == "\n".join([
        f"# Search spaces of the tuning protocol (`{path}`)", "",
        f"> Generated by `railbench tune spaces --protocol {path}`; do not edit.",
        "> Ranges are closed; `log` ranges are sampled uniformly in log scale. The reference "
        "value (the method's default, trial 0 of every study) lies in each range.", "",
        "| method | parameter | range | scale | reference |", "|---|---|---|---|---|",
        "| ddpg-her-bc | `actor_lr` | [0.0001, 0.003] | log | 0.001 |",
        "| ddpg-her-bc | `critic_lr` | [0.0001, 0.003] | log | 0.001 |",
        "| ddpg-her-bc | `batch_size` | {128, 256, 512} | choice | 256 |",
        "| ddpg-her-bc | `polyak` | [0.9, 0.99] | linear | 0.95 |",
        "| ddpg-her-bc | `noise_std` | [0.05, 0.4] | linear | 0.2 |",
        "| ddpg-her-bc | `random_action_probability` | [0, 0.5] | linear | 0.3 |",
        "| ddpg-her-bc | `bc_loss_weight` | [0.001, 0.1] | log | 0.0078 |",
        "| ddpg-her-bc | `q_filter` | {true, false} | choice | true |",
        "| ddpg-her-bc | `demo_batch_size` | {32, 64, 128, 256} | choice | 128 |",
        "| ddpg-her-bc | *9 parameters* | | | |"]) + "\n"
