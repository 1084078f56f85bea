"""The emulated arm: PinocchioArmPlant, OperatorHand, ContactWall. Every loop is bounded; no
assertion depends on wall-clock time."""

import numpy as np
import pytest

from hw_core.robot.description import load_plant_data
from hw_core.robot.model import RobotModel
from hw_core.robot.plant import (
    ContactWall,
    OperatorHand,
    PinocchioArmPlant,
    PressScript,
    SineScript,
    SumOfSources,
    TanhFriction,
)

DT = 0.002  # s, the CAN loop period the motor emulators use (500 Hz)
HOME = np.array(load_plant_data()["operator_hand"]["home"])  # rad
LEADER_KP = np.array([240.0, 240.0, 240.0, 240.0, 24.0, 31.0, 25.0, 16.0])  # openarm_teleop leader
LEADER_KD = np.array([3.0, 3.0, 3.0, 3.0, 0.2, 0.2, 0.2, 0.2])


def run(plant, seconds, motor_torque):
    """Step the plant for `seconds` with motor_torque(plant) held over each DT."""
    for _ in range(int(round(seconds / DT))):
        plant.step(motor_torque(plant), DT)


def gravity_and_friction_bias(plant):
    """What a leader controller adds: g(q) plus the friction model's constant offset Fo."""
    return plant.model.gravity(plant.q) + plant.friction.Fo


# ---- the interface the motor emulator uses ----

def test_state_and_step_interface():
    plant = PinocchioArmPlant(q0=HOME)
    q, dq = plant.state()
    assert q.shape == (8,) and dq.shape == (8,)
    np.testing.assert_array_equal(q, HOME)
    q[0] = 99.0  # a copy: the plant is untouched
    assert plant.state()[0][0] == HOME[0]
    for _ in range(7):
        plant.step(np.zeros(8), DT)
    assert plant.t == pytest.approx(7 * DT, abs=1e-12)  # time lives in the plant
    plant.step(np.zeros(8), 0.0105)  # not a multiple of the substep: split evenly
    assert plant.t == pytest.approx(7 * DT + 0.0105, abs=1e-12)


def test_bad_step_inputs_are_rejected():
    plant = PinocchioArmPlant()
    with pytest.raises(ValueError, match="tau_motor"):
        plant.step(np.zeros(7), DT)
    with pytest.raises(ValueError, match="tau_motor"):
        plant.step(np.full(8, np.nan), DT)
    for bad_dt in (0.0, -DT, float("nan"), 5.0):
        with pytest.raises(ValueError, match="dt"):
            plant.step(np.zeros(8), bad_dt)
    np.testing.assert_array_equal(plant.state()[0], np.zeros(8))  # nothing was integrated


def test_external_source_gets_plant_time_and_state():
    seen = []

    def push(t, q, dq):
        seen.append(t)
        return np.zeros(8)

    plant = PinocchioArmPlant(external=push, max_substep_s=0.001)
    plant.step(np.zeros(8), DT)
    plant.step(np.zeros(8), DT)
    assert seen == pytest.approx([0.0, 0.001, 0.002, 0.003])


# ---- physics ----

def test_energy_is_conserved_in_a_free_swing_without_friction():
    # released from rest away from the hanging pose: 0.4 s of swinging under gravity alone
    start = np.array([0.3, 0.6, 0.3, 1.0, 0.3, 0.2, 0.3, -0.5])
    plant = PinocchioArmPlant(q0=start, friction=False, joint_stops=False)
    model = plant.model

    def energy():
        return model.kinetic_energy(plant.q, plant.dq) + model.potential_energy(plant.q)

    e0, worst_drift, peak_kinetic = energy(), 0.0, 0.0
    for _ in range(200):
        plant.step(np.zeros(8), DT)
        worst_drift = max(worst_drift, abs(energy() - e0))
        peak_kinetic = max(peak_kinetic, model.kinetic_energy(plant.q, plant.dq))
    assert peak_kinetic > 1.0  # J: it really swung
    assert worst_drift < 0.01 * peak_kinetic  # symplectic Euler, 1 ms substeps: ~0.3 % seen


def test_gravity_compensation_holds_the_arm_still():
    plant = PinocchioArmPlant(q0=HOME)
    run(plant, 1.0, gravity_and_friction_bias)
    q, dq = plant.state()
    assert np.abs(q - HOME).max() < 1e-9
    assert np.abs(dq).max() < 1e-9

    frictionless = PinocchioArmPlant(q0=HOME, friction=False)
    run(frictionless, 1.0, lambda p: p.model.gravity(p.q))
    assert np.abs(frictionless.state()[0] - HOME).max() < 1e-9


def test_without_compensation_the_arm_falls():
    plant = PinocchioArmPlant(q0=HOME)
    run(plant, 0.5, lambda p: np.zeros(8))
    assert plant.q[3] < HOME[3] - 0.3  # the elbow drops (rad)


def test_friction_slows_a_free_swing():
    start = np.array([0.3, 0.6, 0.3, 1.0, 0.3, 0.2, 0.3, -0.5])
    speeds = []
    for friction in (False, True):
        plant = PinocchioArmPlant(q0=start, friction=friction, joint_stops=False)
        run(plant, 0.3, lambda p: np.zeros(8))
        speeds.append(plant.model.kinetic_energy(plant.q, plant.dq))
    assert speeds[1] < 0.8 * speeds[0]


def test_friction_model_is_openarm_teleop_leader():
    friction = TanhFriction.leader()
    assert friction.Fc[0] == 0.306 and friction.k[5] == 242.287 and friction.Fo[7] == -0.050
    w = np.linspace(-2.0, 2.0, 41)  # rad/s
    for j in range(8):
        tau = [friction.torque(np.full(8, x))[j] for x in w]
        assert np.all(np.diff(tau) > 0)  # resists motion more the faster it goes
    torque, slope = friction.torque_and_slope(np.zeros(8))
    np.testing.assert_allclose(torque, friction.Fo)
    np.testing.assert_allclose(slope, friction.Fv + friction.Fc * friction.k)


def test_joint_stop_is_a_stiff_spring():
    plant = PinocchioArmPlant(q0=HOME)
    push = np.zeros(8)
    push[3] = -27.0  # N*m: joint4 at full effort toward its lower limit 0 rad
    run(plant, 2.0, lambda p: gravity_and_friction_bias(p) + push)
    depth = load_plant_data()["joint_stop"]["depth_rad"]
    assert plant.q[3] == pytest.approx(-depth, abs=0.01)  # sinks ~depth_rad, no further
    assert abs(plant.dq[3]) < 1e-3


def test_leader_gains_held_over_2ms_are_stable():
    # how the motor emulators drive the plant: MIT PD torque, updated every 2 ms
    plant = PinocchioArmPlant(q0=HOME)
    target = HOME + 0.1
    run(plant, 2.0, lambda p: LEADER_KP * (target - p.q) - LEADER_KD * p.dq + p.model.gravity(p.q))
    assert np.abs(plant.q - target).max() < 0.01
    assert np.abs(plant.dq).max() < 0.01


def test_table_mount_plant():
    plant = PinocchioArmPlant(mount="table", q0=HOME)
    assert plant.model.mount_name == "table"
    run(plant, 0.5, gravity_and_friction_bias)
    assert np.abs(plant.q - HOME).max() < 1e-9


# ---- the operator's hand and the contact wall ----

def test_operator_hand_pulls_toward_its_target():
    target = HOME + np.array([0.3, 0.2, 0.2, 0.3, 0.3, 0.2, 0.3, 0.2])
    hand = OperatorHand(script=lambda t: (target, np.zeros(8)))
    first_push = hand(0.0, HOME, np.zeros(8))
    assert np.all(np.sign(first_push) == np.sign(target - HOME))
    plant = PinocchioArmPlant(q0=HOME, external=hand)
    run(plant, 2.0, gravity_and_friction_bias)
    remaining = np.abs(target - plant.q) / np.abs(target - HOME)
    assert remaining.max() < 0.2, remaining


def test_operator_hand_follows_a_sine_script():
    script = SineScript.default()
    q_start, dq_start = script(0.0)
    np.testing.assert_allclose(q_start, HOME)  # starts at home, smoothly
    plant = PinocchioArmPlant(q0=HOME, external=OperatorHand(script))
    travelled = np.zeros(8)
    for _ in range(1000):  # 2 s
        q_before = plant.q.copy()
        plant.step(gravity_and_friction_bias(plant), DT)
        travelled += np.abs(plant.q - q_before)
        assert plant.model.within_limits(plant.q).all()
    q_target, _ = script(plant.t)
    assert np.abs(q_target - plant.q).max() < 0.15  # rad: follows, with a lag
    assert travelled.min() > 0.05  # rad: every joint moved


def test_press_script_goes_in_holds_and_comes_back():
    press = PressScript(HOME, "joint4", offset=0.4, ramp_s=0.5, hold_s=1.0)
    assert press(0.0)[0][3] == HOME[3]
    assert press(0.5)[0][3] == pytest.approx(HOME[3] + 0.4)
    assert press(1.2)[0][3] == pytest.approx(HOME[3] + 0.4)
    assert press(press.duration_s + 0.1)[0][3] == HOME[3]
    others = [0, 1, 2, 4, 5, 6, 7]
    np.testing.assert_array_equal(press(0.7)[0][others], HOME[others])


def test_press_script_repeats_when_asked():
    press = PressScript(HOME, "joint4", offset=0.4, ramp_s=0.5, hold_s=1.0, start_s=1.0, repeat_s=4.0)
    for start in (1.0, 5.0, 9.0):
        assert press(start)[0][3] == HOME[3]
        assert press(start + 1.0)[0][3] == pytest.approx(HOME[3] + 0.4)
        assert press(start + 3.0)[0][3] == HOME[3]
    with pytest.raises(ValueError, match="repeat_s"):
        PressScript(HOME, "joint4", offset=0.4, ramp_s=0.5, hold_s=1.0, repeat_s=1.5)


def test_contact_wall_pushes_back():
    wall = ContactWall("joint4", threshold=1.4, stiffness=50.0, damping=0.5)
    inside = HOME.copy()
    inside[3] = 1.5
    tau = wall(0.0, inside, np.zeros(8))
    assert tau[3] == pytest.approx(-50.0 * 0.1) and np.count_nonzero(tau) == 1
    assert wall.penetration(inside) == pytest.approx(0.1)
    assert not np.any(wall(0.0, HOME, np.zeros(8)))  # clear of the wall: no torque
    below = ContactWall(3, threshold=1.0, stiffness=50.0, side="below")
    low = HOME.copy()
    low[3] = 0.9
    assert below(0.0, low, np.zeros(8))[3] == pytest.approx(50.0 * 0.1)


def max_penetration(wall, extra_motor_torque=None):
    """Press joint4 0.4 rad past home, with a wall 0.2 rad past home; deepest point [rad]."""
    press = PressScript(HOME, "joint4", offset=0.4, ramp_s=0.5, hold_s=1.0)
    sources = [OperatorHand(script=press)] + ([wall] if wall is not None else [])
    plant = PinocchioArmPlant(q0=HOME, external=SumOfSources(*sources))
    deepest = 0.0
    for _ in range(int(round(press.duration_s / DT))):
        tau = gravity_and_friction_bias(plant)
        if extra_motor_torque is not None:
            tau = tau + extra_motor_torque(plant)
        plant.step(tau, DT)
        deepest = max(deepest, plant.q[3] - (HOME[3] + 0.2))
    return deepest


def test_the_wall_limits_how_far_the_hand_presses():
    free = max_penetration(None)
    soft = max_penetration(ContactWall("joint4", HOME[3] + 0.2, stiffness=20.0))
    stiff = max_penetration(ContactWall("joint4", HOME[3] + 0.2, stiffness=100.0))
    assert free > 0.15  # without a wall the hand gets (nearly) all the way
    assert stiff < soft < free


def test_rendered_feedback_reduces_penetration():
    # the pattern later haptics tests use: a motor torque resisting the contact
    threshold = HOME[3] + 0.2
    wall = ContactWall("joint4", threshold, stiffness=20.0)

    def rendered(plant):
        tau = np.zeros(8)
        tau[3] = -20.0 * max(0.0, plant.q[3] - threshold)  # N*m
        return tau

    assert max_penetration(wall, rendered) < 0.8 * max_penetration(wall)


def test_default_plant_carries_rotor_inertia():
    # without it the light gripper (~4e-5 kg*m^2) is unstable under the leader's 2 ms MIT damping
    plant = PinocchioArmPlant()
    assert plant.model.pin_model.armature.min() > 0.0
    rigid = PinocchioArmPlant(model=RobotModel.load())
    assert rigid.model.pin_model.armature.max() == 0.0
