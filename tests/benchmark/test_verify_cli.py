"""`railbench verify` (`nox -s verify`): the quick reproduction check picks one committed run
per CPU model, says which CPU each needs for bit-identity, and fails only where a run
recorded on this machine's model does not repeat itself."""

from __future__ import annotations

import json
from pathlib import Path

from benchmark import cli
from benchmark.common import provenance
from benchmark.measure import reproduction as verify


def _run(study: Path, name: str, *, method: str = "rail", task: str = "Push",
         cpus: tuple[str, ...] = ("CPU A",), dirty: bool = False, listed: bool = True,
         state: str = "done") -> None:
    directory = study / "runs" / name
    directory.mkdir(parents=True)
    git = {"commit": "1" * 40, "dirty": dirty}
    segments = [{"provenance": {"git": git, "host": {"cpu": cpu}}} for cpu in cpus]
    (directory / "run.json").write_text(json.dumps({
        "spec": {"method": method, "task": task, "seed": 0, "budget_env_steps": 100},
        "method_config": {}, "provenance": segments[0]["provenance"], "segments": segments}))
    (directory / "status.json").write_text(json.dumps({"state": state}))
    if listed:
        index_path = study / "study.json"
        index = json.loads(index_path.read_text()) if index_path.exists() else {"runs": []}
        index["runs"].append({"directory": f"runs/{name}"})
        index_path.write_text(json.dumps(index))


def test_one_clean_single_segment_push_rail_run_per_cpu_model(tmp_path: Path) -> None:
    study = tmp_path / "study"
    _run(study, "a0-resumed", cpus=("CPU A", "CPU A"))  # two segments: not a plain replay
    _run(study, "a1")
    _run(study, "a2")  # CPU A again: a1 comes first
    _run(study, "b0", cpus=("CPU B",))
    _run(study, "c0-ddpg", method="ddpg-her", cpus=("CPU C",))
    _run(study, "d0-pick", task="PickAndPlace", cpus=("CPU D",))
    _run(study, "e0-dirty", cpus=("CPU E",), dirty=True)
    _run(study, "f0-unlisted", cpus=("CPU F",), listed=False)
    _run(study, "g0-failed", cpus=("CPU G",), state="failed")
    assert [p.name for p in verify.quick_check_runs(study)] == ["a1", "b0"]


def test_the_committed_record_has_a_run_for_each_of_its_cpu_models() -> None:
    chosen = verify.quick_check_runs()
    cpus = [verify.segment_cpus(verify.read_run_record(d))[0] for d in chosen]
    assert len(chosen) >= 2 and len(set(cpus)) == len(cpus)


def _fake_verify(reproduced: dict[str, bool], recorded_on: dict[str, str]):
    def verify_run(directory: Path, steps: int) -> verify.Verification:
        name = Path(directory).name
        return verify.Verification(Path(directory), "1" * 40, False, 2, steps,
                                   reproduced[name], "detail",
                                   (recorded_on[name], provenance.cpu_model()))
    return verify_run


def test_it_fails_only_where_this_cpu_models_run_differs(tmp_path: Path, monkeypatch,
                                                         capsys) -> None:
    here = provenance.cpu_model()
    study = tmp_path / "study"
    _run(study, "mine", cpus=(here,))
    _run(study, "theirs", cpus=("Another CPU",))
    monkeypatch.setattr(verify, "QUICK_STUDY", study)
    monkeypatch.setattr(verify, "quick_check_runs", lambda s=study: [
        study / "runs" / "mine", study / "runs" / "theirs"])
    on = {"mine": here, "theirs": "Another CPU"}
    out = tmp_path / "audit.md"
    monkeypatch.setattr(verify, "verify_run", _fake_verify({"mine": True, "theirs": False}, on))
    assert cli.main(["verify", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"replaying the first {verify.QUICK_STEPS} env steps of 2 "
                               "recorded run(s)")
    assert lines[0].endswith(f"(this machine: {here}):")
    assert lines[1:3] == [f"  {study / 'runs' / 'mine'}: expects {here}",
                          f"  {study / 'runs' / 'theirs'}: expects Another CPU"]
    assert lines[-1] == (f"1 of 2 reproduced exactly; 1 of the 1 recorded on this CPU model "
                         f"({here}) did")
    assert out.exists()
    monkeypatch.setattr(verify, "verify_run", _fake_verify({"mine": False, "theirs": True}, on))
    assert cli.main(["verify", "--out", str(out)]) == 1
    assert capsys.readouterr().out.splitlines()[-1] == (
        f"1 of 2 reproduced exactly; 0 of the 1 recorded on this CPU model ({here}) did")


def test_the_default_audit_goes_under_runs() -> None:
    args = verify.build_parser("railbench verify").parse_args([])
    assert args.out == Path("runs/verify/reproduction.md") and args.runs == []
