"""The motor emulator and the emulated arm, driven frame by frame (no bus, no threads)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hw_core.can import protocol as P
from hw_core.can.emulator import OVER_TEMPERATURE, ArmEmulator, RigidJointsPlant
from hw_core.can.motor import openarm_v10_motors

MOTORS = openarm_v10_motors()
JOINT3 = MOTORS[2]  # DM4340, send 0x03, recv 0x13


def only_feedback(replies, config=JOINT3, mapping=None) -> P.Feedback:
    """The single feedback frame in `replies`, decoded."""
    assert len(replies) == 1, replies
    assert replies[0].arbitration_id == config.recv_id
    fb = P.decode_feedback(replies[0], mapping or config.motor_type)
    assert fb.motor_id == config.send_id & 0xF
    return fb


def torque_step(mtype: str) -> float:
    m = P.motor_type(mtype)
    return P.quantisation_step(-m.t_max, m.t_max, P.TORQUE_BITS)


def enable(emu: ArmEmulator, config=JOINT3) -> P.Feedback:
    return only_feedback(emu.handle(P.enable_frame(config.send_id)), config)


def mit(emu: ArmEmulator, cmd: P.MitCommand, config=JOINT3) -> P.Feedback:
    return only_feedback(emu.handle(P.encode_mit_command(config.send_id, config.motor_type, cmd)), config)


def refresh(emu: ArmEmulator, config=JOINT3) -> P.Feedback:
    return only_feedback(emu.handle(P.encode_refresh(config.send_id)), config)


def read(emu: ArmEmulator, register: int, config=JOINT3):
    replies = emu.handle(P.encode_register_read(config.send_id, register))
    if not replies:
        return None
    (reply,) = replies
    assert P.is_register_reply(reply, config.send_id, P.SystemOp.READ, register)
    return P.decode_register_reply(reply).value


def write(emu: ArmEmulator, register: int, value, config=JOINT3) -> bool:
    replies = emu.handle(P.encode_register_write(config.send_id, register, value))
    return bool(replies) and P.is_register_reply(replies[0], config.send_id, P.SystemOp.WRITE, register)


# --- answering ----------------------------------------------------------------------------------


def test_every_motor_answers_each_command_with_one_feedback_on_its_master_id():
    emu = ArmEmulator()
    for config in MOTORS:
        for frame in (
            P.encode_mit_command(config.send_id, config.motor_type, P.MitCommand()),
            P.enable_frame(config.send_id),
            P.disable_frame(config.send_id),
            P.encode_refresh(config.send_id),
        ):
            only_feedback(emu.handle(frame), config)


def test_frames_for_nobody_get_no_answer():
    emu = ArmEmulator()
    assert emu.handle(P.Frame(0x30, bytes(8))) == []  # no motor has send id 0x30
    assert emu.handle(P.Frame(0x13, bytes(8))) == []  # a feedback id: not a command
    assert emu.handle(P.encode_refresh(0x09)) == []  # 0x7FF, but for a motor that is not there
    assert emu.ignored_frames == 3


def test_disabled_motor_answers_with_state_0_and_applies_no_torque():
    emu = ArmEmulator()
    fb = mit(emu, P.MitCommand(p=1.0, kp=100, kd=1, t=20))
    assert fb.state is P.MotorState.DISABLED
    assert abs(fb.t) <= torque_step("DM4340")
    emu.advance(0.2)
    q, dq = emu.plant.state()
    assert np.all(q == 0) and np.all(dq == 0)
    assert np.all(emu.applied_torques() == 0)


def test_enable_and_disable():
    emu = ArmEmulator()
    assert enable(emu).state is P.MotorState.ENABLED
    assert emu.motor("joint3").enabled
    fb = only_feedback(emu.handle(P.disable_frame(JOINT3.send_id)))
    assert fb.state is P.MotorState.DISABLED
    mit(emu, P.MitCommand(t=5))
    emu.advance(0.01)
    assert emu.applied_torques()[2] == 0


# --- the MIT law ----------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    p=st.floats(-12.5, 12.5),
    v=st.floats(-10, 10),
    kp=st.floats(0, 500),
    kd=st.floats(0, 5),
    t=st.floats(-28, 28),
    q=st.floats(-3, 3),
    dq=st.floats(-5, 5),
)
def test_enabled_motor_applies_the_mit_law_clipped_to_t_max(p, v, kp, kd, t, q, dq):
    plant = RigidJointsPlant(q0=[0, 0, q, 0, 0, 0, 0, 0], dq0=[0, 0, dq, 0, 0, 0, 0, 0])
    emu = ArmEmulator(plant)
    enable(emu)
    frame = P.encode_mit_command(JOINT3.send_id, "DM4340", P.MitCommand(p, v, kp, kd, t))
    sent = P.decode_mit_command(frame, "DM4340")  # what the motor reads, after quantisation
    expected = sent.kp * (sent.p - q) + sent.kd * (sent.v - dq) + sent.t
    expected = min(max(expected, -28.0), 28.0)
    fb = only_feedback(emu.handle(frame))
    assert emu.motor("joint3").applied_torque == pytest.approx(expected, abs=1e-9)
    # the torque it reports is the torque it applies (up to the 12-bit quantisation)
    assert abs(fb.t - expected) <= torque_step("DM4340") * (1 + 1e-9)


class RecordingPlant(RigidJointsPlant):
    """A rigid-joints plant that keeps the torques it was stepped with."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.torques = []  # one tau[8] per step

    def step(self, tau_motor, dt):
        self.torques.append(np.array(tau_motor))
        super().step(tau_motor, dt)


def test_reported_torque_is_the_torque_the_plant_receives():
    plant = RecordingPlant()
    emu = ArmEmulator(plant)
    for config in MOTORS:
        enable(emu, config)
        mit(emu, P.MitCommand(p=0.2, kp=20, kd=0.5, t=0.5), config)
    emu.advance(0.05)  # joints moving: the torque changes every step
    reported = [refresh(emu, config).t for config in MOTORS]
    emu.advance(emu.substep_s)  # exactly one plant step
    applied = plant.torques[-1]
    assert np.any(applied != 0)
    for i, config in enumerate(MOTORS):
        assert abs(reported[i] - applied[i]) <= torque_step(config.motor_type) * (1 + 1e-9)


def test_pd_command_brings_every_joint_to_its_target():
    emu = ArmEmulator()
    for config in MOTORS:
        enable(emu, config)
        mit(emu, P.MitCommand(p=0.3, kp=30, kd=2), config)
    for _ in range(3000):  # 3 s at 1 kHz
        emu.advance(0.001)
    q, dq = emu.plant.state()
    assert np.allclose(q, 0.3, atol=5e-3), q  # within the 16-bit position step of 0.3 rad
    assert np.allclose(dq, 0.0, atol=1e-2)
    assert emu.time_s == pytest.approx(3.0)


def test_arm_emulator_steps_any_plant_with_the_motor_torques():
    class FakePlant:
        def __init__(self):
            self.steps = []

        def state(self):
            return np.zeros(8), np.zeros(8)

        def step(self, tau_motor, dt):
            self.steps.append((np.array(tau_motor), dt))

    plant = FakePlant()
    emu = ArmEmulator(plant, substep_s=0.0005)
    enable(emu)
    mit(emu, P.MitCommand(t=3.0))
    emu.advance(0.002)
    assert len(plant.steps) == 4 and all(dt == pytest.approx(0.0005) for _, dt in plant.steps)
    tau, _ = plant.steps[0]
    assert tau[2] == pytest.approx(P.decode_mit_command(P.encode_mit_command(3, "DM4340", P.MitCommand(t=3.0)), "DM4340").t)
    assert np.all(np.delete(tau, 2) == 0)


def test_plant_with_the_wrong_number_of_joints_is_refused():
    with pytest.raises(ValueError, match="7 joints"):
        ArmEmulator(RigidJointsPlant(inertia=[1] * 7, damping=[0] * 7))


# --- zero, clear error, command timeout ------------------------------------------------------------


def test_set_zero_makes_the_current_position_zero():
    emu = ArmEmulator(RigidJointsPlant(q0=[0, 0, 1.0, 0, 0, 0, 0, 0]))
    assert refresh(emu).p == pytest.approx(1.0, abs=1e-3)
    only_feedback(emu.handle(P.set_zero_frame(JOINT3.send_id)))
    assert abs(refresh(emu).p) <= 1e-3
    # holding p = 0 now holds the plant at 1.0 rad: no torque
    enable(emu)
    fb = mit(emu, P.MitCommand(p=0.0, kp=50, kd=1))
    assert abs(fb.t) <= 50 * 0.0004 + torque_step("DM4340")


def test_command_timeout_drops_out_of_enable_with_0xD():
    emu = ArmEmulator()
    assert write(emu, P.Register.TIMEOUT, 200)  # 200 * 50 µs = 10 ms
    enable(emu)
    mit(emu, P.MitCommand(t=2.0))
    emu.advance(0.008)
    mit(emu, P.MitCommand(t=2.0))  # a command in time restarts the clock
    emu.advance(0.008)
    assert refresh(emu).state is P.MotorState.ENABLED  # a refresh on 0x7FF is not a command
    emu.advance(0.004)  # 12 ms since the last command
    fb = refresh(emu)
    assert fb.state is P.MotorState.COMMUNICATION_LOST and fb.state == 0xD
    assert emu.applied_torques()[2] == 0 and abs(fb.t) <= torque_step("DM4340")
    # enabling again needs a clear-error first
    assert enable(emu).state == 0xD
    assert only_feedback(emu.handle(P.clear_error_frame(JOINT3.send_id))).state is P.MotorState.DISABLED
    assert enable(emu).state is P.MotorState.ENABLED


def test_no_command_timeout_when_the_register_is_0():
    emu = ArmEmulator()
    enable(emu)
    emu.advance(1.0)
    assert refresh(emu).state is P.MotorState.ENABLED


# --- registers ----------------------------------------------------------------------------------


def test_register_defaults_reflect_the_configuration():
    emu = ArmEmulator()
    assert read(emu, P.Register.MST_ID) == 0x13
    assert read(emu, P.Register.ESC_ID) == 0x03
    assert read(emu, P.Register.CTRL_MODE) == P.ControlMode.MIT
    assert read(emu, P.Register.TIMEOUT) == 0
    assert (read(emu, P.Register.PMAX), read(emu, P.Register.VMAX), read(emu, P.Register.TMAX)) == (12.5, 10.0, 28.0)
    assert read(emu, 50) is None  # a register the emulator does not hold: no answer


def test_a_motor_of_another_actual_type_answers_that_types_ranges_and_maps_with_them():
    emu = ArmEmulator(actual_types={"joint3": "DM4310"})  # configured DM4340, flashed as a DM4310
    assert (read(emu, P.Register.PMAX), read(emu, P.Register.VMAX), read(emu, P.Register.TMAX)) == (12.5, 30.0, 10.0)
    assert read(emu, P.Register.TMAX, MOTORS[3]) == 28.0  # the others are what they are configured as
    enable(emu)
    # 20 N·m by the DM4340 mapping the host believes in is 10 N·m·(20/28) by the motor's own.
    only_feedback(emu.handle(P.encode_mit_command(3, "DM4340", P.MitCommand(t=20.0))), mapping="DM4310")
    emu.advance(0.001)
    assert emu.motor("joint3").applied_torque == pytest.approx(20.0 * 10.0 / 28.0, abs=2 * torque_step("DM4340"))
    with pytest.raises(ValueError, match="joint9"):
        ArmEmulator(actual_types={"joint9": "DM4310"})


def test_a_late_motor_answers_and_says_it_is_late():
    emu = ArmEmulator()
    emu.motor("joint3").late = True
    replies, late = emu.handle_with_lateness(P.encode_refresh(3))
    assert late and len(replies) == 1
    assert emu.handle_with_lateness(P.encode_refresh(4))[1] is False


def test_register_write_changes_the_mapping_and_the_clip():
    emu = ArmEmulator()
    assert write(emu, P.Register.TMAX, 20.0)
    assert read(emu, P.Register.TMAX) == 20.0
    enable(emu)
    limits20 = P.MotorType("DM4340", 12.5, 10.0, 20.0)
    frame = P.encode_mit_command(3, limits20, P.MitCommand(t=15.0))  # a host that knows TMAX = 20
    fb = only_feedback(emu.handle(frame), mapping=limits20)
    assert fb.t == pytest.approx(15.0, abs=2 * torque_step("DM4340"))
    mit_huge = P.encode_mit_command(3, limits20, P.MitCommand(p=12.5, kp=500))
    only_feedback(emu.handle(mit_huge), mapping=limits20)
    assert emu.motor("joint3").applied_torque == 20.0


def test_read_only_and_invalid_register_writes_are_refused():
    emu = ArmEmulator()
    assert not write(emu, P.Register.GR, 10.0)
    assert not write(emu, P.Register.CTRL_MODE, 7)
    assert not write(emu, P.Register.TMAX, -1.0)
    assert read(emu, P.Register.CTRL_MODE) == 1


def test_save_only_while_disabled():
    emu = ArmEmulator()
    motor = emu.motor("joint3")
    write(emu, P.Register.TIMEOUT, 400)
    enable(emu)
    assert emu.handle(P.encode_save(3)) == []
    assert motor.saved_registers[P.Register.TIMEOUT] == 0
    emu.handle(P.disable_frame(3))
    (reply,) = emu.handle(P.encode_save(3))
    assert reply == P.Frame(0x13, P.encode_save(3).data)
    assert motor.saved_registers[P.Register.TIMEOUT] == 400


def test_other_control_mode_ignores_mit_commands_but_answers():
    emu = ArmEmulator()
    assert write(emu, P.Register.CTRL_MODE, P.ControlMode.POS_VEL)
    enable(emu)
    fb = mit(emu, P.MitCommand(t=10))
    assert fb.state is P.MotorState.ENABLED and abs(fb.t) <= torque_step("DM4340")


def test_new_ids_take_effect_after_the_reply():
    emu = ArmEmulator()
    assert write(emu, P.Register.MST_ID, 0x23)  # the reply still comes on 0x13
    (reply,) = emu.handle(P.encode_refresh(3))
    assert reply.arbitration_id == 0x23
    assert write(emu, P.Register.ESC_ID, 0x0B)  # replies on the new master id 0x23
    assert emu.handle(P.encode_refresh(3)) == []
    (reply,) = emu.handle(P.encode_refresh(0x0B))
    assert reply.arbitration_id == 0x23 and reply.data[0] & 0xF == 0xB


# --- injected faults ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "code",
    [
        P.MotorState.OVER_VOLTAGE,
        P.MotorState.UNDER_VOLTAGE,
        P.MotorState.OVER_CURRENT,
        P.MotorState.MOS_OVER_TEMPERATURE,
        P.MotorState.COIL_OVER_TEMPERATURE,
        P.MotorState.OVERLOAD,
    ],
)
def test_injected_fault_is_reported_and_stops_torque(code):
    emu = ArmEmulator()
    enable(emu)
    mit(emu, P.MitCommand(t=5))
    emu.motor("joint3").inject_fault(code)
    fb = mit(emu, P.MitCommand(t=5))
    assert fb.state == code and fb.is_error
    emu.advance(0.01)
    assert emu.applied_torques()[2] == 0
    if code is P.MotorState.MOS_OVER_TEMPERATURE:
        assert fb.t_mos == OVER_TEMPERATURE
    if code is P.MotorState.COIL_OVER_TEMPERATURE:
        assert fb.t_rotor == OVER_TEMPERATURE
    clear = only_feedback(emu.handle(P.clear_error_frame(3)))
    assert clear.state is P.MotorState.DISABLED and clear.t_mos < 100


def test_silent_motor_obeys_but_answers_nothing():
    emu = ArmEmulator()
    emu.motor("joint3").silent = True
    assert emu.handle(P.enable_frame(3)) == []
    assert emu.motor("joint3").enabled
    assert emu.handle(P.encode_register_read(3, P.Register.MST_ID)) == []


def test_corrupt_motor_answers_with_frames_that_do_not_decode():
    emu = ArmEmulator()
    emu.motor("joint3").corrupt = True
    (reply,) = emu.handle(P.enable_frame(3))
    with pytest.raises(P.FrameError):
        P.decode_feedback(reply, "DM4340")


def test_frame_counts_tell_what_arrived():
    emu = ArmEmulator()
    emu.handle(P.enable_frame(1))
    emu.handle(P.encode_mit_command(1, "DM8009", P.MitCommand()))
    emu.handle(P.encode_register_read(2, P.Register.PMAX))
    emu.handle(P.encode_refresh(2))
    assert emu.frame_counts == {"enable": 1, "mit": 1, "read": 1, "refresh": 1}


# --- the rigid-joints plant -------------------------------------------------------------------------


def test_rigid_plant_integrates_a_constant_torque_as_a_double_integrator():
    plant = RigidJointsPlant(inertia=[0.5] * 8, damping=[0.0] * 8)
    tau = np.full(8, 1.0)  # N·m -> 2 rad/s²
    for _ in range(1000):
        plant.step(tau, 0.001)
    q, dq = plant.state()
    assert np.allclose(dq, 2.0)
    assert np.allclose(q, 1.0, rtol=2e-3)  # 1/2 a t² = 1 rad (semi-implicit Euler: 1.001)


def test_rigid_plant_damping_slows_a_free_joint_down():
    plant = RigidJointsPlant(inertia=[0.1] * 8, damping=[0.2] * 8, dq0=[1.0] * 8)
    for _ in range(1000):
        plant.step(np.zeros(8), 0.001)
    _, dq = plant.state()
    assert np.allclose(dq, math.exp(-2.0), rtol=2e-3)  # exp(-b/I t), b/I = 2 /s, t = 1 s


def test_rigid_plant_rejects_bad_parameters():
    with pytest.raises(ValueError):
        RigidJointsPlant(inertia=[0.0] * 8)
    with pytest.raises(ValueError):
        RigidJointsPlant(inertia=[1.0] * 8, damping=[0.1] * 7)
