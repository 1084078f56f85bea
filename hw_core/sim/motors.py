"""The follower's motors as MuJoCo actuators: OpenArm's follower gains and the Damiao limits.

Each joint's motor runs the MIT law at every physics step (1 kHz):

    tau = clip(kp (p_ref - q) + kd (v_ref - dq) + t_ff, -tau_max, tau_max)      [N*m]

as a MuJoCo `general` actuator: force = kp * ctrl - kp * q - kd * dq, clamped to forcerange,
with ctrl = p_ref + (kd v_ref + t_ff) / kp. The follower (follower.py) sets ctrl; MuJoCo
evaluates the law and the clamp on the current q, dq at each step. The actuator force is what
the motor reports as its torque (gravity + contact + inertia, as a real motor's current does).
"""

from __future__ import annotations

import numpy as np

from hw_core.robot.description import ARM_JOINTS, JOINT_NAMES, load_data

# OpenArm follower gains, joint1..joint7, gripper (openarm_teleop's follower configuration).
FOLLOWER_KP = np.array([240.0, 240.0, 240.0, 240.0, 24.0, 31.0, 25.0, 16.0])  # N*m/rad
FOLLOWER_KD = np.array([3.0, 3.0, 3.0, 3.0, 0.2, 0.2, 0.2, 0.2])              # N*m*s/rad

# The Damiao motors' MIT torque range (TMAX) [N*m]: what a motor can produce at most.
MOTOR_TORQUE_LIMIT_NM = {"DM8009": 54.0, "DM4340": 28.0, "DM4310": 10.0}


def motor_types() -> list[str]:
    """Motor type per joint, JOINT_NAMES order."""
    data = load_data()
    return [data["joints"][name]["motor"] for name in ARM_JOINTS] + [data["gripper"]["motor"]]


def torque_limits() -> np.ndarray:
    """(8,) N*m: each joint's motor torque limit."""
    return np.array([MOTOR_TORQUE_LIMIT_NM[m] for m in motor_types()])


def actuators_xml(kp=FOLLOWER_KP, kd=FOLLOWER_KD) -> str:
    """<actuator> children: one MIT motor per joint, in JOINT_NAMES order."""
    limits = torque_limits()
    out = []
    for name, p, d, t in zip(JOINT_NAMES, kp, kd, limits):
        out.append(f'<general name="{name}_motor" joint="{name}" gaintype="fixed" gainprm="{p}" '
                   f'biastype="affine" biasprm="0 {-p} {-d}" forcelimited="true" '
                   f'forcerange="{-t} {t}" ctrllimited="false"/>')
    return "".join(out)

