"""Suite-wide set-up.

No test renders in this process, so MuJoCo and dm_control are told not to
look for an OpenGL back-end (which would fail or be slow on a headless
machine). The one render test runs in a subprocess with MUJOCO_GL=egl.
This must happen before anything imports mujoco or dm_control.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "disable")
# Tests record runs from whatever tree they run in; the refusal itself has its own test.
os.environ.setdefault("RAILBENCH_ALLOW_DIRTY", "1")
