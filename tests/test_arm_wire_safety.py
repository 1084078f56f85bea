"""What reaches the wire: every MIT frame the leader sends, decoded, against the clamp."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hw_core.arm.leader import LeaderControl, LeaderLimits
from hw_core.can.bus import ArmConfig, BusConfig, MotorBus
from hw_core.can.emulator import ArmEmulator
from hw_core.can.emulator_server import InProcessArmBus
from hw_core.can.protocol import Frame, decode_mit_command, quantisation_step
from hw_core.robot.model import RobotModel
from hw_core.robot.plant import PinocchioArmPlant

MODEL = RobotModel.load("body")
FB_CLAMP = np.array([6.0, 6.0, 4.0, 4.0, 1.5, 1.5, 1.5, 1.0])
HOME = [0.0, 0.2, 0.0, 1.2, 0.0, 0.0, 0.0, -0.5]


class TappedBus(InProcessArmBus):
    """The emulated arm's bus, keeping every frame the host sends."""

    def __init__(self, emulator):
        super().__init__(emulator)
        self.sent: list[Frame] = []

    def send(self, msg, timeout=None):
        self.sent.append(Frame(msg.arbitration_id, bytes(msg.data)))
        super().send(msg, timeout)


anything = st.floats(allow_nan=True, allow_infinity=True) | st.floats(-1e9, 1e9)


@settings(max_examples=40, deadline=None)
@given(commands=st.lists(st.tuples(st.lists(anything, min_size=8, max_size=8),
                                   st.sampled_from(["RUN", "DEGRADED", "SAFE", "ESTOP"]),
                                   st.floats(-0.1, 0.1)),
                         min_size=1, max_size=8),
       wire_clamp=st.lists(st.floats(0.0, 60.0), min_size=8, max_size=8))
def test_no_frame_on_the_bus_carries_a_torque_above_the_clamp(commands, wire_clamp):
    wire_clamp = np.array(wire_clamp)
    emulator = ArmEmulator(PinocchioArmPlant(q0=HOME), substep_s=0.001)
    bus = TappedBus(emulator)
    limits = LeaderLimits(feedback_clamp_nm=FB_CLAMP, wire_clamp_nm=wire_clamp, staleness_s=0.05,
                          status_timeout_s=0.5, velocity_limit=np.full(8, 6.0),
                          lower=MODEL.limits.lower, upper=MODEL.limits.upper, ramp_s=0.0)
    control = LeaderControl(MODEL.gravity, limits)
    with MotorBus(BusConfig(interface="virtual", channel="t"), ArmConfig(), bus=bus) as motors:
        motors.enable()
        control.start(0.0)
        q, dq, _ = motors.state_arrays()
        for k, (tau, mode, stamp_skew) in enumerate(commands):
            now = 0.002 * k
            control.on_status(mode, True, now)
            control.on_torque_command(tau, int((now + stamp_skew) * 1e9), True, now)
            wire, _ = control.compute(now, int(now * 1e9), q, dq)
            motors.send_torques(wire)
            q, dq, _ = motors.state_arrays()
    bus.shutdown()
    mit = [f for f in bus.sent if f.arbitration_id in range(1, 9) and f.data[:7] != b"\xff" * 7]
    assert mit, "the leader sent no MIT frames"
    for frame in mit:
        motor = motors.motors[frame.arbitration_id - 1].config
        cmd = decode_mit_command(frame, motor.limits)
        step = quantisation_step(-motor.limits.t_max, motor.limits.t_max, 12)
        assert abs(cmd.t) <= wire_clamp[frame.arbitration_id - 1] + step
        assert cmd.kp == 0 and cmd.kd == 0            # the leader only ever sends torque
