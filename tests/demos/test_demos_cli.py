"""``railbench demos generate | info | report``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmark.cli import main
from benchmark.demos import datasets


@pytest.fixture(autouse=True)
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _one_line_error(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err
    return err


def test_generate_writes_and_prints_the_path(tmp_path: Path, capsys) -> None:
    out = tmp_path / "push.npz"
    assert main(["demos", "generate", "--task", "Push", "--level", "poor", "--episodes", "3",
                 "--seed", "0", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "Push poor: success" in printed
    loaded = datasets.load_dataset(out, expected_task="Push")
    assert (loaded.level, loaded.n_episodes, loaded.metadata["seed"]) == ("poor", 3, 0)


def test_generate_defaults_to_the_cache(cache: Path, capsys) -> None:
    assert main(["demos", "generate", "--task", "PickAndPlace", "--level", "good",
                 "--episodes", "2", "--seed", "4"]) == 0
    captured = capsys.readouterr()
    path = cache / "demos" / "PickAndPlace-good-n2-s4.npz"
    assert f"wrote {path}" in captured.out
    assert "PickAndPlace good" in captured.err  # the progress bar
    assert path.is_file()


def test_info_prints_metadata_and_quality(tmp_path: Path, capsys) -> None:
    out = tmp_path / "d.npz"
    main(["demos", "generate", "--task", "Push", "--level", "medium", "--episodes", "2",
          "--out", str(out), "--quiet"])
    capsys.readouterr()
    assert main(["demos", "info", str(out)]) == 0
    printed = capsys.readouterr().out
    for needle in ("Push / medium", "success rate:", "mean return:", "mean final dist.:",
                   "action_noise_std=", "numpy", "checksum sha256:"):
        assert needle in printed


@pytest.mark.parametrize("content", [b"", b"not a zip at all", b"PK\x03\x04truncated"])
def test_info_on_a_bad_file_is_a_one_line_error(tmp_path: Path, capsys, content: bytes) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(content)
    assert main(["demos", "info", str(bad)]) == 2
    _one_line_error(capsys, "railbench demos info: error:", str(bad), "not a readable")


def test_info_on_a_tampered_file_or_the_wrong_task(tmp_path: Path, capsys) -> None:
    out = tmp_path / "d.npz"
    main(["demos", "generate", "--task", "Push", "--level", "good", "--episodes", "2",
          "--out", str(out), "--quiet"])
    capsys.readouterr()
    assert main(["demos", "info", str(out), "--task", "PickAndPlace"]) == 2
    _one_line_error(capsys, str(out), "expected 'PickAndPlace'")
    data = bytearray(out.read_bytes())
    data[len(data) // 2] ^= 0x01
    out.write_bytes(bytes(data))
    assert main(["demos", "info", str(out)]) == 2
    _one_line_error(capsys, str(out))


def test_info_on_a_missing_file(tmp_path: Path, capsys) -> None:
    assert main(["demos", "info", str(tmp_path / "none.npz")]) == 2
    _one_line_error(capsys, "dataset file not found")


def test_unknown_level_or_task_is_refused(capsys) -> None:
    with pytest.raises(SystemExit) as error:
        main(["demos", "generate", "--task", "Push", "--level", "awful"])
    assert error.value.code == 2
    assert "invalid choice: 'awful'" in capsys.readouterr().err


def test_a_bad_levels_file_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    levels = tmp_path / "levels.toml"
    from benchmark.demos.quality import DEFAULT_LEVELS_PATH

    levels.write_text(DEFAULT_LEVELS_PATH.read_text().replace("action_noise_std = 0.05",
                                                              "noise = 0.05", 1))
    out = tmp_path / "d.npz"
    assert main(["demos", "generate", "--task", "Push", "--level", "good", "--episodes", "1",
                 "--levels", str(levels), "--out", str(out), "--quiet"]) == 2
    _one_line_error(capsys, str(levels), "[Push.good] unknown degradation field 'noise'")
    assert not out.exists()


def test_report_writes_markdown_figure_and_table(tmp_path: Path, capsys) -> None:
    out_dir = tmp_path / "report"
    assert main(["demos", "report", "--tasks", "Push", "--episodes", "3", "--seed", "0",
                 "--out-dir", str(out_dir), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "generated" in printed
    text = (out_dir / "quality.md").read_text()
    for needle in ("## Push", "| expert | 1.00 |", "| poor | 0.25 |", "## Provenance",
                   "railbench demos report --tasks Push --episodes 3", "git_commit",
                   "package_versions", "host"):
        assert needle in text, needle
    assert (out_dir / "quality.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = json.loads((out_dir / "quality.json").read_text())
    assert [row["level"] for row in table["rows"]] == ["expert", "good", "medium", "poor"]
    # A second report reuses the cached datasets.
    assert main(["demos", "report", "--tasks", "Push", "--episodes", "3", "--seed", "0",
                 "--out-dir", str(out_dir), "--quiet"]) == 0
    assert capsys.readouterr().out.count("reused") == 4
