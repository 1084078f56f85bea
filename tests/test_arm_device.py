"""The arm opened by config (hw_core/arm/device.py), emulated, without processes: the fault
drills that need the bus's own checks (a motor of the wrong type, a late motor)."""

import pytest

from hw_core.arm.device import FaultDrill, open_arm
from hw_core.can.bus import MotorFault, MotorMismatch
from hw_core.config import ArmSection, ConfigError, FaultConfig, load_task


def test_a_motor_of_the_wrong_type_is_refused_at_enable():
    arm = ArmSection(fault=FaultConfig(kind="wrong_type", motor="joint4"))
    with open_arm("leader", arm, "body") as opened:
        with pytest.raises(MotorMismatch) as caught:
            opened.motors.enable()
        assert not opened.motors.enabled
    assert caught.value.motors == ("joint4",)
    assert "joint4 (DM4340, id 0x04): register TMAX (23) reads 10, the configured DM4340 needs 28" in str(caught.value)


def test_the_late_drill_makes_the_motor_late_and_the_bus_faults_it():
    with open_arm("leader", ArmSection(), "body") as opened:
        motors = opened.motors
        motors.enable()
        drill = FaultDrill(FaultConfig(kind="late", motor="joint2", after_s=1.0), opened.emulator, start_s=0.0)
        drill.poll(0.5)
        assert not opened.emulator.motor("joint2").late
        drill.poll(1.0)
        assert opened.emulator.motor("joint2").late
        with pytest.raises(MotorFault, match=r"joint2 \(DM8009, id 0x02\): answers late"):
            for _ in range(2 * motors.arm.late_window):
                motors.send_torques([0.0] * 8)


def test_the_late_limit_comes_from_the_task(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text("[leader]\nmotor_late_limit = 20\n")
    cfg = load_task(str(path))
    with open_arm("leader", cfg.leader, "body") as opened:
        assert opened.motors.arm.late_limit == 20


def test_a_drill_on_no_such_motor_names_the_key(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text('[leader.fault]\nkind = "late"\nmotor = "elbow"\n')
    with pytest.raises(ConfigError, match=r"\[leader.fault\] motor: 'elbow' is not one of joint1"):
        load_task(str(path))
