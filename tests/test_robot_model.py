"""The robot description and RobotModel: against the reference OpenArm URDF, and on their own."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from hw_core.robot.description import (
    DESCRIPTION_JSON,
    JOINT_NAMES,
    URDF_PATH,
    Mount,
    build_urdf,
    fingers_as_one_body,
    load_data,
)
from hw_core.robot.model import RobotModel

REPO = Path(__file__).resolve().parents[1]
REFERENCE_URDF = REPO / ".." / "shared" / "reference" / "openarm" / "openarm_v10_right_arm.urdf"
needs_reference = pytest.mark.skipif(
    not REFERENCE_URDF.exists(),
    reason=f"reference URDF not found at {REFERENCE_URDF} (only in the project's workspace)",
)
# Our description carries the very figures of the reference URDF (openarm_description's URDF
# yaml, not the newer openarm_mujoco masses), so g(q) may differ only by floating-point
# summation order (~1e-15 N*m seen); 1e-9 N*m leaves room for other Pinocchio builds.
GRAVITY_TOLERANCE_NM = 1e-9
POSE_TOLERANCE_M = 1e-12

ARM = list(range(7))  # joint1..joint7


@pytest.fixture(scope="module")
def model():
    return RobotModel.load()


@pytest.fixture(scope="module")
def reference():
    ref = pin.buildModelFromUrdf(str(REFERENCE_URDF))  # fingers as 2 independent prismatic joints
    return ref, ref.createData()


def random_configurations(model, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(model.limits.lower, model.limits.upper, size=(n, len(JOINT_NAMES)))


def reference_q(ref, q, finger_opening):
    """The reference configuration for our q: arm joints by name, both fingers at one opening."""
    q_ref = pin.neutral(ref)
    for i, name in enumerate(JOINT_NAMES[:7]):
        q_ref[ref.joints[ref.getJointId(f"openarm_right_{name}")].idx_q] = q[i]
    for finger in ("openarm_right_finger_joint1", "openarm_right_finger_joint2"):
        q_ref[ref.joints[ref.getJointId(finger)].idx_q] = finger_opening
    return q_ref


def reference_index(ref, name):
    return ref.joints[ref.getJointId(name)].idx_v


# ---- the description ----

def test_generator_reproduces_committed_urdf():
    assert build_urdf(Mount.body()) == URDF_PATH.read_text(), (
        "hw_core/robot/data/openarm_v10_right.urdf is stale: run python -m hw_core.robot.description"
    )


def test_description_has_seven_revolute_joints_and_one_gripper_joint(model):
    assert model.joint_names == JOINT_NAMES
    assert JOINT_NAMES == ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7", "gripper")
    for i in range(1, model.pin_model.njoints):
        assert model.pin_model.joints[i].shortname().startswith("JointModelR")  # revolute
    assert "mesh" not in URDF_PATH.read_text()


def test_data_is_attributed():
    data = load_data()
    assert "Apache-2.0" in data["license"] and "Enactic" in data["license"]
    notice = DESCRIPTION_JSON.parent / "NOTICE"
    assert "Apache" in notice.read_text() and (DESCRIPTION_JSON.parent / "LICENSE-Apache-2.0.txt").exists()


def test_fingers_lumped_keep_mass_and_centre_of_mass():
    data = load_data()
    fingers = data["fingers"]
    mass, com, inertia = fingers_as_one_body(fingers)
    assert mass == pytest.approx(2 * fingers["left_finger"]["mass"])
    assert com == pytest.approx([0.0064528, 0.006, 0.0369685])
    assert np.linalg.eigvalsh(np.array(inertia)).min() > 0.0  # a physical inertia


# ---- against the reference URDF ----

@needs_reference
def test_gravity_matches_reference_urdf(model, reference):
    ref, ref_data = reference
    worst = np.zeros(7)
    rng = np.random.default_rng(1)
    for q in random_configurations(model, 300):
        opening = rng.uniform(0.0, 0.044)  # m, any opening: the fingers' common com stays put
        g_ref = pin.computeGeneralizedGravity(ref, ref_data, reference_q(ref, q, opening))
        g_ref_arm = np.array([g_ref[reference_index(ref, f"openarm_right_{n}")] for n in JOINT_NAMES[:7]])
        worst = np.maximum(worst, np.abs(model.gravity(q)[ARM] - g_ref_arm))
        # the finger pair (mimic) feels no net gravity; neither does our gripper joint
        pair = g_ref[reference_index(ref, "openarm_right_finger_joint1")] + \
            g_ref[reference_index(ref, "openarm_right_finger_joint2")]
        assert abs(pair) < GRAVITY_TOLERANCE_NM
        assert abs(model.gravity(q)[7]) < GRAVITY_TOLERANCE_NM
    assert worst.max() < GRAVITY_TOLERANCE_NM, f"max |g - g_ref| per joint [N*m]: {worst}"


@needs_reference
def test_tcp_pose_matches_reference_urdf(model, reference):
    ref, ref_data = reference
    tcp_ref = ref.getFrameId("openarm_right_hand_tcp")
    for q in random_configurations(model, 50, seed=2):
        pin.framesForwardKinematics(ref, ref_data, reference_q(ref, q, 0.0))
        assert np.abs(model.tcp_pose(q) - ref_data.oMf[tcp_ref].homogeneous).max() < POSE_TOLERANCE_M


@needs_reference
def test_arm_mass_matrix_matches_reference_with_fingers_closed(model, reference):
    ref, ref_data = reference
    arm_ref = [reference_index(ref, f"openarm_right_{n}") for n in JOINT_NAMES[:7]]
    for q in random_configurations(model, 20, seed=3):
        q[7] = 0.0  # our gripper at 0 = the reference fingers closed: the same rigid body
        m_ref = pin.crba(ref, ref_data, reference_q(ref, q, 0.0))
        m_ref = np.triu(m_ref) + np.triu(m_ref, 1).T
        np.testing.assert_allclose(model.mass_matrix(q)[:7, :7], m_ref[np.ix_(arm_ref, arm_ref)],
                                   atol=1e-12)


@needs_reference
def test_limits_match_reference_urdf(model, reference):
    ref, _ = reference
    for i, name in enumerate(JOINT_NAMES[:7]):
        j = ref.joints[ref.getJointId(f"openarm_right_{name}")].idx_q
        assert model.limits.lower[i] == ref.lowerPositionLimit[j]
        assert model.limits.upper[i] == ref.upperPositionLimit[j]
        assert model.limits.velocity[i] == ref.velocityLimit[j]
        assert model.limits.effort[i] == ref.effortLimit[j]


# ---- on its own ----

def test_at_zero_the_arm_hangs_down_on_the_body(model):
    q0 = np.zeros(8)
    base = model.frame_pose(q0, "link0")[:3, 3]
    tcp = model.tcp_pose(q0)[:3, 3]
    assert tcp[2] < base[2] - 0.5  # m: about the arm's length below the base
    # hanging, every link's com lies (nearly) under its joint axes: g(0) ~ 0
    peak = np.abs([model.gravity(q) for q in random_configurations(model, 200)]).max(axis=0)
    g0 = model.gravity(q0)
    assert np.all(np.abs(g0) < 0.12), g0  # N*m: a few mm of com offset, vs peaks of ~10 N*m
    assert np.abs(g0[:2]).max() < 0.02 * peak[:2].max()


def test_gravity_is_the_static_torque(model):
    for q in random_configurations(model, 5, seed=4):
        zero = np.zeros(8)
        np.testing.assert_allclose(model.inverse_dynamics(q, zero, zero), model.gravity(q), atol=1e-12)
        np.testing.assert_allclose(model.forward_dynamics(q, zero, model.gravity(q)), zero, atol=1e-9)


def test_forward_and_inverse_dynamics_agree(model):
    rng = np.random.default_rng(5)
    for q in random_configurations(model, 10, seed=5):
        dq, tau = rng.normal(size=8), rng.normal(size=8)
        ddq = model.forward_dynamics(q, dq, tau)
        np.testing.assert_allclose(model.inverse_dynamics(q, dq, ddq), tau, atol=1e-9)
        m = model.mass_matrix(q)
        np.testing.assert_allclose(m, m.T)
        assert np.linalg.eigvalsh(m).min() > 0.0
        np.testing.assert_allclose(m @ ddq + model.nonlinear_effects(q, dq), tau, atol=1e-9)


def test_armature_adds_to_the_mass_matrix_not_to_gravity():
    rigid, geared = RobotModel.load(), RobotModel.load(with_armature=True)
    q = random_configurations(rigid, 1, seed=6)[0]
    added = np.diag(geared.mass_matrix(q) - rigid.mass_matrix(q))
    np.testing.assert_allclose(added, geared.pin_model.armature)
    assert added.min() > 0.0
    np.testing.assert_allclose(geared.gravity(q), rigid.gravity(q))


def test_table_mount_base_upright():
    table = RobotModel.load("table")
    assert table.mount_name == "table"
    np.testing.assert_allclose(table.frame_pose(np.zeros(8), "link0"), np.eye(4), atol=1e-12)
    for q in random_configurations(table, 20, seed=7):
        assert abs(table.gravity(q)[0]) < 1e-12  # joint1 axis vertical: gravity cannot turn it
    custom = RobotModel.load(Mount(xyz=(0.1, 0.0, 0.7), rpy=(0.0, 0.0, 0.0)))
    assert custom.frame_pose(np.zeros(8), "link0")[:3, 3] == pytest.approx([0.1, 0.0, 0.7])


def test_limits_and_clamping(model):
    lim = model.limits
    assert np.all(lim.lower < lim.upper) and np.all(lim.velocity > 0) and np.all(lim.effort > 0)
    assert lim.lower[7] == pytest.approx(-1.0472) and lim.upper[7] == 0.0  # gripper, motor rad
    assert list(lim.effort) == [40, 40, 27, 27, 7, 7, 7, 7]
    far = np.full(8, 100.0)
    np.testing.assert_array_equal(model.clamp_to_limits(far), lim.upper)
    np.testing.assert_array_equal(model.clamp_to_limits(-far), lim.lower)
    np.testing.assert_array_equal(model.clamp_effort(-far), -lim.effort)
    np.testing.assert_array_equal(model.clamp_velocity(far), lim.velocity)
    assert model.within_limits(model.clamp_to_limits(far)).all()


def test_bad_inputs_are_rejected_clearly(model):
    with pytest.raises(ValueError, match="8 values"):
        model.gravity(np.zeros(7))
    with pytest.raises(ValueError, match="finite"):
        model.gravity([0, 0, 0, np.nan, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="unknown mount"):
        Mount.named("moon")
    with pytest.raises(ValueError, match="no frame"):
        model.frame_pose(np.zeros(8), "nose")


def test_jacobian_matches_finite_differences(model):
    q = random_configurations(model, 1, seed=8)[0]
    jac = model.frame_jacobian(q)
    eps = 1e-7
    for i in range(8):
        dq = np.zeros(8)
        dq[i] = eps
        velocity = (model.tcp_pose(q + dq)[:3, 3] - model.tcp_pose(q - dq)[:3, 3]) / (2 * eps)
        np.testing.assert_allclose(jac[:3, i], velocity, atol=1e-6)


def test_masses(model):
    masses = model.link_masses()
    assert list(masses) == list(JOINT_NAMES)
    data = load_data()["links"]
    assert masses["joint7"] == pytest.approx(data["link7"]["mass"] + data["hand"]["mass"])
    assert model.moving_mass() == pytest.approx(4.7468, abs=1e-3)


def test_model_imports_no_transport_or_can():
    code = ("import sys, hw_core.robot.model, hw_core.robot.plant; "
            "bad = [m for m in ('zenoh', 'can') if m in sys.modules]; print(bad); sys.exit(bool(bad))")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr


def test_bench_gravity_reports_microseconds():
    from hw_core.robot.bench import bench_gravity

    result = bench_gravity(20)
    assert result["n"] == 20
    for key in ("gravity_us", "forward_dynamics_us", "plant_step_2ms_us"):
        assert result[key] > 0.0
    json.dumps(result)
