"""``railbench demo-play`` on the tasks."""

from __future__ import annotations

import re

import pytest

from benchmark.cli import main


def test_demo_play_prints_a_success_rate(capsys) -> None:
    assert main(["demo-play", "--task", "Reach", "--episodes", "3", "--quiet"]) == 0
    out = capsys.readouterr().out
    match = re.search(r"Reach: scripted demonstrator success (\d\.\d{3}) \((\d)/3 episodes", out)
    assert match, out
    rate, successes = float(match.group(1)), int(match.group(2))
    assert rate == pytest.approx(successes / 3, abs=5e-4)
    assert rate == 1.0  # Reach's script is a proportional controller to the goal


def test_demo_play_rejects_an_unknown_task(capsys) -> None:
    with pytest.raises(SystemExit) as error:
        main(["demo-play", "--task", "Pusj", "--episodes", "1", "--quiet"])
    assert error.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_demo_play_rejects_zero_episodes(capsys) -> None:
    assert main(["demo-play", "--task", "Reach", "--episodes", "0", "--quiet"]) == 2
    assert "episodes must be >= 1" in capsys.readouterr().err


def test_demos_play_is_the_same_command(capsys) -> None:
    assert main(["demos", "play", "--task", "Reach", "--episodes", "2", "--quiet"]) == 0
    new = capsys.readouterr().out
    assert main(["demo-play", "--task", "Reach", "--episodes", "2", "--quiet"]) == 0
    assert capsys.readouterr().out == new and "scripted demonstrator success" in new


def test_help_is_plain_text(capsys) -> None:
    import pytest

    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert "``" not in text and "railbench" in text
