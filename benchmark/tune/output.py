"""The files a tuning study leaves beside its tuned-parameter file
(:mod:`benchmark.study.tuned_params` reads that file): the parameter importances and their
plot, and the TOML writer (tomllib reads, nothing in the standard library writes)."""

from __future__ import annotations

import io
import json
import math
import re
import textwrap
import tomllib
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from benchmark.study.tuned_params import DEFAULT_TUNED_ROOT, tuned_params_path

if TYPE_CHECKING:
    import optuna

def importance_plot_path(task: str, method: str, demo_level: str | None = None,
                         root: Path | str = DEFAULT_TUNED_ROOT) -> Path:
    """``<root>/<task>/<method>[-<demo_level>]-importance.png``."""
    path = tuned_params_path(task, method, demo_level, root)
    return path.with_name(path.stem + "-importance.png")


def parameter_importances(study: optuna.Study) -> tuple[dict[str, float], str | None]:
    """Optuna's PED-ANOVA importances of the complete trials, and a note where they carry
    no information (too few trials, a single parameter, indistinguishable trials)."""
    import optuna
    from optuna.trial import TrialState

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(complete) < 2:
        return {}, (f"importances need at least 2 complete trials; the study has "
                    f"{len(complete)}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        importances = optuna.importance.get_param_importances(
            study, evaluator=optuna.importance.PedAnovaImportanceEvaluator())
    importances = {name: float(value) for name, value in importances.items()}
    if len(importances) == 1:
        return importances, "a single searched parameter: its importance is 1 by definition"
    # PED-ANOVA warns (and returns equal importances) when its top quantile of trials is
    # all of them: too few trials, or trials it cannot tell apart.
    notes = [str(w.message) for w in caught if "importance" in str(w.message).lower()]
    return importances, (f"importances undetermined ({' '.join(notes)})" if notes else None)


def importance_png(importances: Mapping[str, float], note: str | None, title: str) -> bytes:
    from matplotlib.figure import Figure

    names = sorted(importances, key=lambda name: importances[name])
    figure = Figure(figsize=(6.4, 0.9 + 0.45 * max(len(names), 2)), layout="constrained")
    axes = figure.add_subplot()
    if names:
        axes.barh(names, [importances[name] for name in names], color="tab:blue")
        axes.set_xlim(0, max(1.0, *importances.values()))
        axes.set_xlabel("importance (PED-ANOVA, normalised to sum 1)")
    else:
        axes.set_axis_off()
    if note and not names:
        axes.text(0.5, 0.5, textwrap.fill(note, 60), transform=axes.transAxes, ha="center",
                  va="center", fontsize=10, color="tab:red")
    elif note:
        title += "\n" + textwrap.fill(note, 70)
    axes.set_title(title, fontsize=9)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120)
    return buffer.getvalue()


def same_but_provenance(path: Path, text: str) -> bool:
    """Whether the tuned file at ``path`` says what ``text`` says, apart from the provenance
    of the command that wrote it (an unreadable or missing file is not the same)."""
    try:
        old = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False
    new = tomllib.loads(text)
    for document in (old, new):
        document.get("tuning", {}).pop("provenance", None)
    return old == new


# ----- TOML (tomllib reads, nothing in the standard library writes) ---------------------------
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+\Z")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else _toml_string(key)


def _toml_string(text: str) -> str:
    # JSON string escapes are TOML basic-string escapes; TOML also forbids a raw DEL.
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        value = float(value)
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _toml_table(table: Mapping[str, Any], path: tuple[str, ...]) -> list[str]:
    scalars = [(k, v) for k, v in table.items() if v is not None and not isinstance(v, Mapping)]
    tables = [(k, v) for k, v in table.items() if isinstance(v, Mapping)]
    lines = []
    if path and (scalars or not tables):
        lines.append("[" + ".".join(_toml_key(part) for part in path) + "]")
    lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in scalars)
    for key, value in tables:
        lines.extend(["", *_toml_table(value, (*path, key))])
    return lines


def toml_dumps(document: Mapping[str, Any]) -> str:
    """TOML of nested tables of scalars and lists; None values are left out (TOML has no
    null)."""
    return "\n".join(_toml_table(document, ())).lstrip("\n") + "\n"
