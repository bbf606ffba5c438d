"""Optional extras: what each needs, and the one-line error when it is missing.

Each extra of ``pyproject.toml``'s ``[project.optional-dependencies]`` (but ``dev``) is
listed in :data:`EXTRAS` by the module it provides. Code that needs one calls
:func:`require_extra` (or :func:`require_task_extra` for a task's env); where an import of
such a module fails deeper down, :func:`missing_extra` turns the ``ModuleNotFoundError``
into the same error. The command line prints it as one line and exits with status 2.
"""

from __future__ import annotations

import importlib
from types import ModuleType

INSTALL_COMMAND = 'pip install -c constraints.txt -e ".[{extra}]"'
"""How an extra is installed, from the checkout's root (the pins of constraints.txt)."""

EXTRAS: dict[str, tuple[str, str]] = {
    "gymnasium_robotics": ("fetch", "the Gymnasium-Robotics Fetch envs"),
    "optuna": ("tune", "hyper-parameter tuning"),
    "ray": ("ray", "the Ray executor of the study runner"),
    "psycopg": ("cluster", "a PostgreSQL storage shared by tuning workers on several machines"),
    "minari": ("minari", "the Minari export of the demonstration datasets"),
    "stable_baselines3": ("sb3", "the stable-baselines3 baseline of the training bench"),
    "mutmut": ("mutation", "mutation testing"),
    "imageio_ffmpeg": ("video", "MP4 videos of kept policies"),
}
"""Module -> (the extra that installs it, what it is for)."""


class MissingExtraError(ModuleNotFoundError):
    """A module of an optional extra is not installed; the message is one line naming the
    extra and its install command."""

    def __init__(self, module: str, extra: str, purpose: str | None = None) -> None:
        what = f" ({purpose})" if purpose else ""
        super().__init__(f"this needs the optional extra {extra!r}{what}, which is not "
                         f"installed (no module {module!r}): "
                         f"{INSTALL_COMMAND.format(extra=extra)}", name=module)
        self.extra = extra


def require_extra(module: str, extra: str | None = None,
                  purpose: str | None = None) -> ModuleType:
    """Import ``module`` of an optional extra; :class:`MissingExtraError` if it is missing.

    ``extra`` and ``purpose`` default to :data:`EXTRAS`'s entry for the module."""
    known_extra, known_purpose = EXTRAS.get(module, (None, None))
    extra = extra or known_extra
    if extra is None:
        raise ValueError(f"no optional extra provides {module!r}; known: {sorted(EXTRAS)}")
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as error:
        if error.name is not None and error.name.split(".")[0] != module.split(".")[0]:
            raise  # the extra is there but broken: its own error says more
        raise MissingExtraError(module, extra, purpose or known_purpose) from None


def require_task_extra(task: str) -> None:
    """Check that the extra a registered task's env needs (``TaskRegistration.requires``) is
    installed, e.g. ``fetch`` for ``FetchPush-v4``."""
    import tasks

    requires = tasks.get_registration(task).requires
    if requires is not None:
        require_extra(requires[0], requires[1], f"the env of {task}")


def missing_extra(error: BaseException) -> MissingExtraError | None:
    """The :class:`MissingExtraError` an exception stands for: itself, or a
    ``ModuleNotFoundError`` of a module of :data:`EXTRAS`; None for anything else."""
    if isinstance(error, MissingExtraError):
        return error
    if isinstance(error, ModuleNotFoundError) and error.name:
        module = error.name.split(".")[0]
        if module in EXTRAS:
            extra, purpose = EXTRAS[module]
            return MissingExtraError(module, extra, purpose)
    return None
