"""Rendering an rgb_array frame, in a subprocess with a real GL back-end.

The rest of the suite runs with MUJOCO_GL=disable (tests/conftest.py), and the
back-end is chosen when mujoco is imported, so this test renders in a child
process. It is skipped only when neither EGL nor OSMesa can make a context.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
CHILD = textwrap.dedent(
    """
    import json
    try:
        # With MUJOCO_GL set, importing mujoco already loads the back-end.
        import mujoco
        context = mujoco.GLContext(64, 64)
        context.make_current()
        context.free()
    except Exception as error:  # no usable back-end on this machine
        print(json.dumps({"no_gl": repr(error)}))
        raise SystemExit(0)
    import numpy as np
    import tasks

    env = tasks.make("Push", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    again = env.render()
    for _ in range(10):
        env.step(np.array([1.0, 1.0, 1.0, 0.0], dtype=np.float32))
    moved = env.render()
    env.close()
    print(json.dumps({
        "shape": list(first.shape), "dtype": str(first.dtype),
        "std": float(first.std()), "repeatable": bool((first == again).all()),
        "changed_fraction": float((np.abs(moved.astype(int) - first).sum(-1) > 30).mean()),
    }))
    """
)


def _render_in_child(backend: str) -> dict:
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    result = subprocess.run([sys.executable, "-c", CHILD], cwd=REPO_ROOT, env=env,
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_render_rgb_array() -> None:
    failures = []
    for backend in ("egl", "osmesa"):
        report = _render_in_child(backend)
        if "no_gl" in report:
            failures.append(f"{backend}: {report['no_gl']}")
            continue
        assert report["shape"] == [480, 480, 3] and report["dtype"] == "uint8"
        assert report["std"] > 5.0  # a scene, not a blank frame
        assert report["repeatable"]
        # The gripper moved ~0.3 m towards the camera side: a visible part of the frame changed.
        assert report["changed_fraction"] > 0.002
        return
    pytest.skip("no OpenGL back-end works here: " + "; ".join(failures))


def test_no_render_mode_renders_nothing(make_env) -> None:
    env = make_env("Push")
    env.reset(seed=0)
    assert env.render() is None
