"""The importance plot under a user's matplotlib settings (a matplotlibrc): it is a PNG
whatever ``savefig.format`` says, its in-plot note keeps its 10-point size whatever
``font.size`` says, and a note under the title wraps at 70 characters."""

from __future__ import annotations

from typing import Any

import pytest

from benchmark.tune.output import importance_png


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """The figures ``importance_png`` saves, as drawn (kept at ``savefig``)."""
    from matplotlib.figure import Figure

    figures: list[Any] = []
    real = Figure.savefig

    def keep(self, *args, **kwargs):
        figures.append(self)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return figures


def test_the_plot_is_a_png_and_its_note_ten_point_under_any_rc(drawn: list[Any]) -> None:
    import matplotlib

    with matplotlib.rc_context({"savefig.format": "svg", "font.size": 14}):
        png = importance_png({}, "no trials", "t")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    (text,) = drawn[0].axes[0].texts
    assert text.get_fontsize() == 10


def test_a_note_under_the_title_wraps_at_seventy_characters(drawn: list[Any]) -> None:
    note = "x" * 65 + " abcd" + " tail"  # "x...x abcd" is 70 characters, one more is 71
    importance_png({"a": 1.0}, note, "t")
    assert drawn[0].axes[0].get_title() == "t\n" + "x" * 65 + " abcd\ntail"
    longer = "x" * 65 + " abcde" + " tail"  # 71 characters before the space
    importance_png({"a": 1.0}, longer, "t")
    assert drawn[1].axes[0].get_title() == "t\n" + "x" * 65 + "\nabcde tail"
