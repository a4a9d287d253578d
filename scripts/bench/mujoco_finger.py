"""The same finger in MuJoCo, for the benchmarks' reference: the URDF finger_rl writes, loaded by
MuJoCo's URDF compiler, gravity along -y, joint limits off (the env ends an episode at the range
instead), RK4 at 0.5 ms so that one control step is two MuJoCo steps with the torque held.

load() returns None when MuJoCo is not installed (pip install -e ".[bench]").
"""

from __future__ import annotations

import numpy as np

from finger_rl.model import finger as fg
from finger_rl.model import urdf

SUBSTEPS = 2  # per 1 ms control step


def load(scale: float = 1.0):
    """(mujoco module, MjModel) of the paper finger at `scale`, or None without MuJoCo."""
    try:
        import mujoco
    except ImportError:
        return None
    xml = urdf.urdf_string(fg.PAPER_FINGER.at_scale(scale), mesh_prefix=None)
    head = xml.index(">", xml.index("<robot")) + 1
    compiler = (
        '<mujoco><compiler discardvisual="true" fusestatic="false" balanceinertia="false" '
        'boundmass="0" boundinertia="0"/></mujoco>'
    )
    model = mujoco.MjModel.from_xml_string(xml[:head] + compiler + xml[head:])
    model.opt.gravity[:] = (0.0, -fg.GRAVITY, 0.0)
    model.opt.timestep = 1e-3 / SUBSTEPS
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    model.jnt_limited[:] = 0
    model.dof_damping[:] = 0.0
    model.dof_armature[:] = 0.0
    return mujoco, model


def check_agreement(mujoco, model, dynamics, rng, n=20) -> float:
    """The largest difference of one control step between MuJoCo and finger_rl's dynamics, rad
    or rad/s, from random in-range states (the two are the same model if this is ~1e-12)."""
    data = mujoco.MjData(model)
    worst = 0.0
    for _ in range(n):
        q = rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER)
        v, tau = rng.normal(0, 2, 3), rng.uniform(-0.02, 0.02, 3)
        data.qpos[:], data.qvel[:], data.qfrc_applied[:] = q, v, tau
        mujoco.mj_step(model, data, nstep=SUBSTEPS)
        q1, v1 = dynamics.step(q, v, tau)
        worst = max(worst, float(np.abs(data.qpos - q1).max()), float(np.abs(data.qvel - v1).max()))
    return worst
