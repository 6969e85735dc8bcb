"""Choosing MuJoCo's offscreen OpenGL backend before ``mujoco`` is imported.

MuJoCo picks its GL backend from ``MUJOCO_GL`` once, when the package is imported. A headless render tries
EGL (Mesa's llvmpipe works without a GPU), then OSMesa, each probed in a child process (a backend that fails
to load can take the process down with it); a user's own ``MUJOCO_GL`` is respected as is.
"""

from __future__ import annotations

import os
import subprocess
import sys

BACKENDS = ("egl", "osmesa")
_PROBE = "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); mujoco.Renderer(m, 8, 8).render()"


def probe(backend: str, timeout_s: float = 60.0) -> bool:
    """True if MuJoCo renders offscreen with ``backend`` in a fresh process."""
    env = {**os.environ, "MUJOCO_GL": backend}
    if backend == "osmesa":
        env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def choose_offscreen_backend() -> str:
    """Set ``MUJOCO_GL`` to a backend that works (or keep the user's) and return it.

    Raises RuntimeError with one line when none works or when mujoco was imported before a choice."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if "mujoco" in sys.modules:
        raise RuntimeError("mujoco was imported before an offscreen backend was chosen: set MUJOCO_GL=egl "
                           "(or osmesa) in the environment")
    for backend in BACKENDS:
        if probe(backend):
            os.environ["MUJOCO_GL"] = backend
            if backend == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            return backend
    raise RuntimeError("no offscreen OpenGL: neither EGL nor OSMesa works here (install Mesa's libegl1 / "
                       "libosmesa6, e.g. apt-get install libegl1 libosmesa6)")
