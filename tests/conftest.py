"""Shared fixtures: the Panda URDF, the default scene layout, and models built once per session."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")      # offscreen rendering (tests/test_render.py): chosen before mujoco loads
# The MPC interpreted: compiling every test's pour model and config to C would take minutes; the compiled NLPs
# plan bit for bit as the interpreted ones (tests/test_codegen.py, which turns this back on).
os.environ.setdefault("PHRI_POUR_MPC_COMPILE", "0")

import numpy as np
import pytest

from control.robot_model import RobotModel, ToolMount, panda_urdf_path
from sim.scene import SceneLayout


@pytest.fixture(scope="session")
def urdf():
    return panda_urdf_path()


@pytest.fixture(scope="session")
def layout():
    return SceneLayout()


@pytest.fixture(scope="session")
def robot_model(urdf, layout):
    return RobotModel(urdf, ToolMount(layout.mount_rotation, layout.cup.lip_in_cup()))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
