"""The halving protocol file (benchmark.tune.halving.load_halving_protocol, run_spec,
rung_env_steps, HalvingProtocol.record): each field's refusal with its exact message (the
file and the field named, so a user knows what to fix), the defaults of the optional
fields, the digest a search's state is tied to, what a tuned file records, and the runs a
protocol makes."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import tomllib
from pathlib import Path

import pytest

from benchmark.tune import halving
from benchmark.tune.protocol import ProtocolError

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

GRID = """schema_version = 1
name = "tiny"
tasks = ["Push"]
seeds = [0]
budget_env_steps = 400
demo_levels = ["expert", "poor"]
[evaluation]
every_env_steps = 100
episodes = 2
[methods.ddpg-her-bc]
[methods.ddpg-her]
"""

PROTOCOL = """schema_version = 2
kind = "successive-halving"
task = "Push"
grid = "{grid}"
demo_levels = ["expert", "poor"]
demo_episodes = 2
demo_seed = 3
objective = "auc"
[search]
sampled = 5
rungs = [0.25, 0.5, 1.0]
reduction_factor = 3
sampler = "random"
seed = 7
[selection]
seeds = [10000, 10001]
margin = 0.03
[methods.ddpg-her-bc]
base_overrides = {{hidden_sizes = [32, 32], updates_per_cycle = 5}}
"""


def _write(tmp_path: Path, old: str = "", new: str = "") -> Path:
    """The tiny protocol (and its grid) in ``tmp_path``, ``old`` replaced by ``new``."""
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    text = PROTOCOL.format(grid=grid)
    if old:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "tuning.toml"
    path.write_text(text)
    return path


def _refusal(path: Path) -> str:
    with pytest.raises(ProtocolError) as info:
        halving.load_halving_protocol(path)
    return str(info.value)


REFUSALS = [
    ("schema_version = 2", "schema_version = 1",
     ".schema_version: expected 2 (a halving protocol); got 1"),
    ("schema_version = 2", "",
     ".schema_version: expected 2 (a halving protocol); got None"),
    ('kind = "successive-halving"', "", ".kind: missing (required)"),
    ('kind = "successive-halving"', 'kind = "median"',
     ".kind: expected 'successive-halving'; got 'median'"),
    ('task = "Push"', "", ".task: missing (required)"),
    ('grid = "', 'grod = "', ".grid: missing (required)"),
    ('demo_levels = ["expert", "poor"]', "", ".demo_levels: missing (required)"),
    ('demo_levels = ["expert", "poor"]', 'demo_levels = ["expert", "expert"]',
     ".demo_levels: expected distinct level names; got ['expert', 'expert']"),
    ('demo_levels = ["expert", "poor"]', 'demo_levels = ["expert", 1]',
     ".demo_levels: expected distinct level names; got ['expert', 1]"),
    ('demo_levels = ["expert", "poor"]', "demo_levels = []",
     ".demo_levels: ddpg-her-bc learns from demonstrations; name at least one level"),
    ("demo_episodes = 2", 'demo_episodes = "2"', ".demo_episodes: expected int; got '2'"),
    ("demo_seed = 3", 'demo_seed = "3"', ".demo_seed: expected int; got '3'"),
    ('objective = "auc"', "", ".objective: missing (required)"),
    ('objective = "auc"', 'objective = "final"',
     ".objective: only 'auc' is supported; got 'final'"),
    ("[search]", "[searched]", ".search: missing (required)"),
    ("sampled = 5", "", ".search.sampled: missing (required)"),
    ("sampled = 5", "sampled = 0", ".search.sampled: must be >= 1; got 0"),
    ("rungs = [0.25, 0.5, 1.0]", "", ".search.rungs: missing (required)"),
    ("rungs = [0.25, 0.5, 1.0]", "rungs = []",
     ".search.rungs: expected a list of budget fractions; got []"),
    ("rungs = [0.25, 0.5, 1.0]", "rungs = [true, 1.0]",
     ".search.rungs: expected a list of budget fractions; got [True, 1.0]"),
    ("rungs = [0.25, 0.5, 1.0]", "rungs = [0.25, 0.5]",
     ".search.rungs: expected increasing fractions in (0, 1] ending at 1.0 (the last rung "
     "is the full budget); got [0.25, 0.5]"),
    ("rungs = [0.25, 0.5, 1.0]", "rungs = [0.0, 1.0]",
     ".search.rungs: expected increasing fractions in (0, 1] ending at 1.0 (the last rung "
     "is the full budget); got [0.0, 1.0]"),
    ("rungs = [0.25, 0.5, 1.0]", "rungs = [0.5, 0.5, 1.0]",
     ".search.rungs: expected increasing fractions in (0, 1] ending at 1.0 (the last rung "
     "is the full budget); got [0.5, 0.5, 1.0]"),
    ("rungs = [0.25, 0.5, 1.0]", "rungs = [0.5, 0.25, 1.0]",
     ".search.rungs: expected increasing fractions in (0, 1] ending at 1.0 (the last rung "
     "is the full budget); got [0.5, 0.25, 1.0]"),
    ("rungs = [0.25, 0.5, 1.0]", "rungs = [0.2, 0.25, 1.0]",
     ".search.rungs: ddpg-her-bc: rungs [0.2, 0.25, 1.0] of 400 env steps give [100, 100, "
     "400] in whole evaluation periods (100): need distinct, increasing rungs"),
    ("reduction_factor = 3", "", ".search.reduction_factor: missing (required)"),
    ("reduction_factor = 3", "reduction_factor = 1",
     ".search.reduction_factor: must be >= 2; got 1"),
    ('sampler = "random"', "", ".search.sampler: missing (required)"),
    ('sampler = "random"', 'sampler = "tpe"',
     ".search.sampler: only 'random' is supported; got 'tpe'"),
    ("seed = 7", "", ".search.seed: missing (required)"),
    ("[selection]", "[selected]", ".selection: missing (required)"),
    ("seeds = [10000, 10001]", "", ".selection.seeds: missing (required)"),
    *((("seeds = [10000, 10001]", f"seeds = {seeds}",
        ".selection.seeds: expected two distinct integers >= 10000 (never an evaluation "
        f"seed): the rungs' and the selection's second; got {shown}"))
      for seeds, shown in (("[10000]", "[10000]"), ("[10000, 10000]", "[10000, 10000]"),
                           ("[10000.5, 10001]", "[10000.5, 10001]"),
                           ("[true, 10001]", "[True, 10001]"), ("[3, 10001]", "[3, 10001]"),
                           ("[10000, 10001, 10002]", "[10000, 10001, 10002]"))),
    ("margin = 0.03", "", ".selection.margin: missing (required)"),
    ("margin = 0.03", "margin = -0.5",
     ".selection.margin: must be in [0, 1) (an auc difference); got -0.5"),
    ("margin = 0.03", "margin = 1.0",
     ".selection.margin: must be in [0, 1) (an auc difference); got 1.0"),
    ("margin = 0.03", "margin = 1.5",
     ".selection.margin: must be in [0, 1) (an auc difference); got 1.5"),
    ("[methods.ddpg-her-bc]\nbase_overrides = {hidden_sizes = [32, 32], updates_per_cycle = 5}",
     "", ".methods: missing (required)"),
    ("[methods.ddpg-her-bc]\nbase_overrides = {hidden_sizes = [32, 32], updates_per_cycle = 5}",
     "[methods]", ".methods: expected a table of method names"),
    ("[methods.ddpg-her-bc]\nbase_overrides = {hidden_sizes = [32, 32], updates_per_cycle = 5}",
     "[methods]\nddpg-her-bc = 3", ".methods.ddpg-her-bc: expected a table"),
    ("[selection]", "[evaluation]\nepisodes = \"x\"\n[selection]",
     ".evaluation.episodes: expected int; got 'x'"),
    ('objective = "auc"', 'objective = "auc"\nevaluation = 3',
     ".evaluation: expected dict; got 3"),
    ("base_overrides = {", "eval_episodes = \"x\"\nbase_overrides = {",
     ".methods.ddpg-her-bc.eval_episodes: expected int; got 'x'"),
    ("base_overrides = {", "transfer_to = \"Pick\"\nbase_overrides = {",
     ".methods.ddpg-her-bc.transfer_to: expected list; got 'Pick'"),
    ("base_overrides = {hidden_sizes = [32, 32], updates_per_cycle = 5}", "base_overrides = 5",
     ".methods.ddpg-her-bc.base_overrides: expected dict; got 5"),
    ("[methods.ddpg-her-bc]", "[methods.rail]\n[methods.ddpg-her-bc]",
     ": methods.rail: not a method of grid '{grid}'"),
    ('demo_levels = ["expert", "poor"]', 'demo_levels = ["expert", "nosuch"]',
     ".methods.ddpg-her-bc: unknown demo level 'nosuch'; known: ['expert', 'good', "
     "'medium', 'poor']"),
]


@pytest.mark.parametrize(("old", "new", "message"), REFUSALS)
def test_each_bad_field_is_refused_with_a_message_naming_the_file_and_field(
        tmp_path: Path, old: str, new: str, message: str) -> None:
    """Every check of the file reports ``<file>.<field>: <why>``, exactly; a message that
    named another field, or no file, would send the user to the wrong line."""
    path = _write(tmp_path, old, new)
    assert _refusal(path) == str(path) + message.replace("{grid}", str(tmp_path / "grid.toml"))


def test_an_unknown_method_or_config_field_names_the_methods_entry(tmp_path: Path) -> None:
    """A method the registry lacks, or a fixed override its config lacks, is refused under
    ``methods.<name>``, with the registry's or the config's own words."""
    path = _write(tmp_path, "[methods.ddpg-her-bc]", "[methods.nosuch]\n[methods.ddpg-her-bc]")
    assert _refusal(path).startswith(
        f"{path}.methods.nosuch: unknown method 'nosuch'; available: bc, ddpg-her, ")
    path = _write(tmp_path, "updates_per_cycle = 5", "nosuch = 5")
    assert _refusal(path).startswith(
        f"{path}.methods.ddpg-her-bc: unknown config field(s) ['nosuch'] for DDPGHERBCConfig")


def test_the_limits_themselves_are_accepted(tmp_path: Path) -> None:
    """The edges the checks allow: one sampled configuration, a reduction factor of 2, a
    margin of 0, a method without demonstrations when no level is named."""
    protocol = halving.load_halving_protocol(_write(tmp_path, "sampled = 5", "sampled = 1"))
    assert protocol.sampled == 1
    protocol = halving.load_halving_protocol(
        _write(tmp_path, "reduction_factor = 3", "reduction_factor = 2"))
    assert protocol.reduction_factor == 2
    protocol = halving.load_halving_protocol(_write(tmp_path, "margin = 0.03", "margin = 0"))
    assert protocol.margin == 0.0 and isinstance(protocol.margin, float)
    path = _write(tmp_path, "[methods.ddpg-her-bc]\nbase_overrides = {hidden_sizes = [32, 32], "
                  "updates_per_cycle = 5}", "[methods.ddpg-her]")
    path.write_text(path.read_text().replace('demo_levels = ["expert", "poor"]',
                                             "demo_levels = []"))
    protocol = halving.load_halving_protocol(path)
    assert protocol.demo_levels == () and halving.levels_of(protocol, "ddpg-her") == (None,)


def test_the_fields_read_and_their_defaults(tmp_path: Path) -> None:
    """What the file sets is what the protocol holds; left out, demonstrations default to
    100 episodes of seed 0 and evaluations to the grid's episodes (2 here), a file-wide
    ``[evaluation]`` overrides the grid, a method's ``eval_episodes`` overrides both."""
    path = _write(tmp_path, "[methods.ddpg-her-bc]", "[methods.ddpg-her-bc]\n"
                  'transfer_to = ["PickAndPlace"]')
    protocol = halving.load_halving_protocol(path)
    assert protocol.path == path and protocol.task == "Push"
    assert protocol.grid == str(tmp_path / "grid.toml")
    assert (protocol.demo_levels, protocol.demo_episodes, protocol.demo_seed) == \
        (("expert", "poor"), 2, 3)
    assert (protocol.objective, protocol.sampled, protocol.rungs) == ("auc", 5, (0.25, 0.5, 1.0))
    assert (protocol.reduction_factor, protocol.sampler_seed) == (3, 7)
    assert (protocol.search_seed, protocol.selection_seed, protocol.margin) == \
        (10000, 10001, 0.03)
    assert protocol.methods == {"ddpg-her-bc": halving.MethodRungs(
        400, (100, 200, 400), 100, 2, ("PickAndPlace",),
        {"hidden_sizes": [32, 32], "updates_per_cycle": 5})}

    text = path.read_text().replace("demo_episodes = 2\n", "").replace("demo_seed = 3\n", "")
    path.write_text(text)
    protocol = halving.load_halving_protocol(path)
    assert (protocol.demo_episodes, protocol.demo_seed) == (100, 0)
    path.write_text(text.replace("[selection]", "[evaluation]\nepisodes = 5\n[selection]"))
    assert halving.load_halving_protocol(path).methods["ddpg-her-bc"].eval_episodes == 5
    path.write_text(text.replace("[selection]", "[evaluation]\nepisodes = 5\n[selection]")
                    .replace("base_overrides = {", "eval_episodes = 7\nbase_overrides = {"))
    rungs = halving.load_halving_protocol(path).methods["ddpg-her-bc"]
    assert (rungs.eval_episodes, rungs.transfer_to, rungs.base_overrides) == \
        (7, ("PickAndPlace",), {"hidden_sizes": [32, 32], "updates_per_cycle": 5})
    path.write_text(text.replace("base_overrides = {hidden_sizes = [32, 32], "
                                 "updates_per_cycle = 5}", ""))
    rungs = halving.load_halving_protocol(path).methods["ddpg-her-bc"]
    assert (rungs.transfer_to, rungs.base_overrides) == (("PickAndPlace",), {})


def test_the_digest_is_of_the_settings_not_the_layout(tmp_path: Path) -> None:
    """A search's state is tied to the digest: the first 12 hex of the sha256 of the
    settings as canonical JSON, so reordering the file's keys or adding comments keeps it,
    and changing a setting does not."""
    path = _write(tmp_path)
    digest = halving.load_halving_protocol(path).digest
    data = tomllib.loads(path.read_text())
    assert digest == hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:12]
    assert len(digest) == 12
    lines = path.read_text().splitlines()
    head = lines.index("[search]")
    reordered = ["# a comment", *reversed(lines[1:head]), lines[0], *lines[head:]]
    path.write_text("\n".join(reordered) + "\n")
    assert halving.load_halving_protocol(path).digest == digest
    path.write_text(path.read_text().replace("seed = 7", "seed = 8"))
    assert halving.load_halving_protocol(path).digest != digest


def test_the_record_a_tuned_file_keeps_of_the_protocol(tmp_path: Path) -> None:
    """Every tuned file and search state carries this record: its keys and values are
    what the tuning report and a reader of the file see."""
    path = _write(tmp_path)
    protocol = halving.load_halving_protocol(path)
    assert protocol.record() == {
        "file": str(path), "sha256_12": protocol.digest, "kind": "successive-halving",
        "sampled": 5, "rungs": [0.25, 0.5, 1.0], "reduction_factor": 3, "objective": "auc",
        "grid": str(tmp_path / "grid.toml"), "demo_levels": ["expert", "poor"],
        "seeds": [10000, 10001], "sampler": "random", "sampler_seed": 7, "margin": 0.03}


def test_a_trials_run_is_the_full_budget_run_with_its_overrides(tmp_path: Path) -> None:
    """One run of a trial: the method's grid budget and evaluations, the protocol's
    demonstrations, the fixed overrides under the sampled ones; a sampled field that an
    override fixes is refused, naming it."""
    protocol = halving.load_halving_protocol(_write(tmp_path))
    spec = halving.run_spec(protocol, "ddpg-her-bc", {"actor_lr": 0.01}, 10001, "poor")
    assert (spec.method, spec.task, spec.seed, spec.budget_env_steps) == \
        ("ddpg-her-bc", "Push", 10001, 400)
    assert (spec.demo_level, spec.demo_episodes, spec.demo_seed) == ("poor", 2, 3)
    assert (spec.eval_every_env_steps, spec.eval_episodes) == (100, 2)
    assert spec.config_overrides == {"hidden_sizes": [32, 32], "updates_per_cycle": 5,
                                     "actor_lr": 0.01}
    with pytest.raises(ValueError) as info:
        halving.run_spec(protocol, "ddpg-her-bc", {"updates_per_cycle": 9, "hidden_sizes": [8]},
                         10000, "expert")
    assert str(info.value) == "sampled field(s) ['hidden_sizes', 'updates_per_cycle'] are " \
        "also fixed by base_overrides"


def test_rungs_in_whole_evaluation_periods() -> None:
    """Each rung rounds to whole evaluation periods and the last is the budget; a rung
    rounding to 0 or onto another is refused with the numbers; a rung of one env step
    (evaluations every step) is a rung."""
    assert halving.rung_env_steps(400, [0.25, 0.5, 1.0], 100) == (100, 200, 400)
    assert halving.rung_env_steps(1000, [0.33, 1.0], 100) == (300, 1000)
    assert halving.rung_env_steps(0, [0.25, 1.0], 100) == (0,)
    assert halving.rung_env_steps(4, [0.25, 1.0], 1) == (1, 4)
    with pytest.raises(ValueError) as info:
        halving.rung_env_steps(400, [0.1, 1.0], 100)
    assert str(info.value) == "rungs [0.1, 1.0] of 400 env steps give [0, 400] in whole " \
        "evaluation periods (100): need distinct, increasing rungs"
