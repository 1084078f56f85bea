"""The Damiao MIT protocol layer: mapping, frame layouts, clamping, state codes, system frames."""

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hw_core.can import protocol as P
from hw_core.can.motor import MotorConfig, fault_message, openarm_v10_motors

TYPE_NAMES = sorted(P.MOTOR_TYPES)


def mit_fields(m: P.MotorType) -> dict[str, tuple[float, float, int]]:
    """(lo, hi, bits) of each field of an MIT command for motor type m."""
    return {
        "p": (-m.p_max, m.p_max, P.POSITION_BITS),
        "v": (-m.v_max, m.v_max, P.VELOCITY_BITS),
        "kp": (P.KP_MIN, P.KP_MAX, P.KP_BITS),
        "kd": (P.KD_MIN, P.KD_MAX, P.KD_BITS),
        "t": (-m.t_max, m.t_max, P.TORQUE_BITS),
    }


def within_one_step(x: float, back: float, lo: float, hi: float, bits: int) -> bool:
    step = P.quantisation_step(lo, hi, bits)
    return abs(back - x) <= step * (1 + 1e-9)


# --- motor types ------------------------------------------------------------------------------


def test_openarm_motor_types_have_the_documented_ranges():
    assert P.MOTOR_TYPES["DM8009"] == P.MotorType("DM8009", 12.5, 45.0, 54.0)
    assert P.MOTOR_TYPES["DM4340"] == P.MotorType("DM4340", 12.5, 10.0, 28.0)
    assert P.MOTOR_TYPES["DM4310"] == P.MotorType("DM4310", 12.5, 30.0, 10.0)
    assert len(P.MOTOR_TYPES) == 13  # every type of damiao_mit_limits.yaml


def test_unknown_motor_type_names_the_known_ones():
    with pytest.raises(ValueError, match="DM4310"):
        P.motor_type("DM9999")


def test_types_matching_limits():
    assert P.types_matching_limits(12.5, 45, 54) == ["DM8009"]
    assert set(P.types_matching_limits(12.5, 10, 28)) == {"DM4340", "DM4340_48V"}
    assert P.types_matching_limits(1, 2, 3) == []


# --- float <-> uint mapping -------------------------------------------------------------------


@given(data=st.data())
def test_float_uint_round_trip_within_one_step_for_every_type_and_field(data):
    m = P.MOTOR_TYPES[data.draw(st.sampled_from(TYPE_NAMES))]
    lo, hi, bits = data.draw(st.sampled_from(list(mit_fields(m).values())))
    x = data.draw(st.floats(lo, hi))
    u = P.float_to_uint(x, lo, hi, bits)
    assert 0 <= u <= 2**bits - 1
    back = P.uint_to_float(u, lo, hi, bits)
    assert within_one_step(x, back, lo, hi, bits)
    # truncation: the decoded value never lies above the encoded one (beyond float rounding)
    assert back <= x + 1e-9 * max(1.0, abs(x))


def test_mapping_truncates_as_the_doc_says():
    # int((0 + 12.5) / 25 * 65535) = int(32767.5) = 32767, not 32768
    assert P.float_to_uint(0.0, -12.5, 12.5, 16) == 32767
    # int((0 + 10) / 20 * 4095) = int(2047.5) = 2047
    assert P.float_to_uint(0.0, -10, 10, 12) == 2047
    assert P.float_to_uint(10.0, -10, 10, 12) == 4095
    assert P.float_to_uint(-10.0, -10, 10, 12) == 0


@pytest.mark.parametrize("x, expected", [(1e9, 4095), (math.inf, 4095), (-1e9, 0), (-math.inf, 0)])
def test_mapping_clamps_out_of_range_values(x, expected):
    assert P.float_to_uint(x, -10, 10, 12) == expected


def test_mapping_rejects_nan():
    with pytest.raises(ValueError, match="NaN"):
        P.float_to_uint(math.nan, -10, 10, 12)


# --- MIT command frame --------------------------------------------------------------------------


@given(data=st.data())
def test_mit_command_round_trip_within_one_step_for_every_type(data):
    name = data.draw(st.sampled_from(TYPE_NAMES))
    m = P.MOTOR_TYPES[name]
    fields = mit_fields(m)
    values = {k: data.draw(st.floats(lo, hi), label=k) for k, (lo, hi, _) in fields.items()}
    frame = P.encode_mit_command(0x03, name, P.MitCommand(**values))
    assert frame.arbitration_id == 0x03 and len(frame.data) == 8
    back = P.decode_mit_command(frame, name)
    for k, (lo, hi, bits) in fields.items():
        assert within_one_step(values[k], getattr(back, k), lo, hi, bits), k


@pytest.mark.parametrize("name", TYPE_NAMES)
def test_mit_command_clamps_out_of_range_values(name):
    m = P.MOTOR_TYPES[name]
    huge = P.MitCommand(p=1e6, v=1e6, kp=1e6, kd=1e6, t=1e6)
    at_max = P.MitCommand(p=m.p_max, v=m.v_max, kp=P.KP_MAX, kd=P.KD_MAX, t=m.t_max)
    assert P.encode_mit_command(1, name, huge) == P.encode_mit_command(1, name, at_max)
    assert P.decode_mit_command(P.encode_mit_command(1, name, huge), name) == at_max
    tiny = P.MitCommand(p=-1e6, v=-math.inf, kp=-3.0, kd=-1.0, t=-1e6)
    at_min = P.MitCommand(p=-m.p_max, v=-m.v_max, kp=0.0, kd=0.0, t=-m.t_max)
    assert P.decode_mit_command(P.encode_mit_command(1, name, tiny), name) == at_min


def test_mit_command_rejects_nan():
    with pytest.raises(ValueError):
        P.encode_mit_command(1, "DM4310", P.MitCommand(t=math.nan))


def test_mit_command_bit_layout_zero_command_dm4310():
    # DM4310: P 12.5, V 30, T 10. p = v = kp = kd = t = 0.
    #   p  = int(12.5/25 * 65535)  = 32767 = 0x7FFF
    #   v  = int(30/60 * 4095)     = 2047  = 0x7FF
    #   kp = kd = 0
    #   t  = int(10/20 * 4095)     = 2047  = 0x7FF
    # D0 = p>>8 = 0x7F, D1 = p&FF = 0xFF, D2 = v>>4 = 0x7F, D3 = (v&F)<<4 | kp>>8 = 0xF0,
    # D4 = kp&FF = 0x00, D5 = kd>>4 = 0x00, D6 = (kd&F)<<4 | t>>8 = 0x07, D7 = t&FF = 0xFF
    frame = P.encode_mit_command(0x05, "DM4310", P.MitCommand())
    assert frame == P.Frame(0x05, bytes.fromhex("7F FF 7F F0 00 00 07 FF"))


def test_mit_command_bit_layout_mixed_command_dm8009():
    # DM8009: P 12.5, V 45, T 54. p = 12.5, v = -45, kp = 500, kd = 2.5, t = 27.
    #   p  = 65535 = 0xFFFF              (the top of the range)
    #   v  = 0     = 0x000               (the bottom)
    #   kp = 4095  = 0xFFF
    #   kd = int(2.5/5 * 4095) = int(2047.5) = 2047 = 0x7FF
    #   t  = int((27+54)/108 * 4095) = int(0.75 * 4095) = int(3071.25) = 3071 = 0xBFF
    # D0 = 0xFF, D1 = 0xFF, D2 = 0x00, D3 = 0x0<<4 | 0xF = 0x0F, D4 = 0xFF,
    # D5 = 0x7FF>>4 = 0x7F, D6 = 0xF<<4 | 0xB = 0xFB, D7 = 0xFF
    frame = P.encode_mit_command(0x01, "DM8009", P.MitCommand(p=12.5, v=-45, kp=500, kd=2.5, t=27))
    assert frame.data == bytes.fromhex("FF FF 00 0F FF 7F FB FF")
    back = P.decode_mit_command(frame, "DM8009")
    assert (back.p, back.v, back.kp) == (12.5, -45.0, 500.0)


def test_mit_command_decode_rejects_short_frames():
    with pytest.raises(P.FrameError):
        P.decode_mit_command(P.Frame(1, b"\x00" * 7), "DM4310")


# --- feedback frame -----------------------------------------------------------------------------


STATE_TEXTS = [
    (0x0, "disabled"),
    (0x1, "enabled"),
    (0x8, "over-voltage"),
    (0x9, "under-voltage"),
    (0xA, "over-current"),
    (0xB, "MOS over-temperature"),
    (0xC, "coil over-temperature"),
    (0xD, "communication lost (command timeout)"),
    (0xE, "overload"),
]


@given(data=st.data())
def test_feedback_round_trip_within_one_step_for_every_type_and_code(data):
    name = data.draw(st.sampled_from(TYPE_NAMES))
    m = P.MOTOR_TYPES[name]
    code = data.draw(st.sampled_from([c for c, _ in STATE_TEXTS]))
    p = data.draw(st.floats(-m.p_max, m.p_max))
    v = data.draw(st.floats(-m.v_max, m.v_max))
    t = data.draw(st.floats(-m.t_max, m.t_max))
    t_mos, t_rotor = data.draw(st.integers(0, 255)), data.draw(st.integers(0, 255))
    motor_id = data.draw(st.integers(1, 15))
    frame = P.encode_feedback(0x10 + motor_id, name, motor_id, code, p, v, t, t_mos, t_rotor)
    fb = P.decode_feedback(frame, name)
    assert fb.motor_id == motor_id and fb.state == code and isinstance(fb.state, P.MotorState)
    assert (fb.t_mos, fb.t_rotor) == (t_mos, t_rotor)
    assert within_one_step(p, fb.p, -m.p_max, m.p_max, 16)
    assert within_one_step(v, fb.v, -m.v_max, m.v_max, 12)
    assert within_one_step(t, fb.t, -m.t_max, m.t_max, 12)


def test_feedback_bit_layout_dm4340_over_temperature():
    # DM4340: P 12.5, V 10, T 28. Motor 3, state 0xB, p = -12.5, v = 10, t = 0, 85 °C, 40 °C.
    #   p = 0 = 0x0000, v = 4095 = 0xFFF, t = int(28/56 * 4095) = 2047 = 0x7FF
    # D0 = 0xB<<4 | 3 = 0xB3, D1 = 0x00, D2 = 0x00, D3 = v>>4 = 0xFF,
    # D4 = (v&F)<<4 | t>>8 = 0xF7, D5 = t&FF = 0xFF, D6 = 85 = 0x55, D7 = 40 = 0x28
    frame = P.encode_feedback(0x13, "DM4340", 3, P.MotorState.MOS_OVER_TEMPERATURE, -12.5, 10.0, 0.0, 85, 40)
    assert frame == P.Frame(0x13, bytes.fromhex("B3 00 00 FF F7 FF 55 28"))
    fb = P.decode_feedback(frame, "DM4340")
    assert fb.state is P.MotorState.MOS_OVER_TEMPERATURE and fb.is_error
    assert fb.p == -12.5 and fb.v == 10.0
    assert fb.t == pytest.approx(2047 / 4095 * 56 - 28)  # -0.0068 N·m: half a step below zero


def test_feedback_decode_by_hand_dm8009():
    # DM8009 (P 12.5, V 45, T 54). Bytes 11 80 00 80 08 00 1E 1C:
    # motor 1, state 1 (enabled); p = 0x8000 = 32768 -> 32768/65535*25 - 12.5 = +0.000191 rad
    # v = 0x800 = 2048 -> 2048/4095*90 - 45 = +0.011 rad/s; t = 0x800 -> 2048/4095*108 - 54
    # MOS 30 °C, rotor 28 °C.
    fb = P.decode_feedback(P.Frame(0x11, bytes.fromhex("11 80 00 80 08 00 1E 1C")), "DM8009")
    assert fb.motor_id == 1 and fb.state is P.MotorState.ENABLED
    assert fb.p == pytest.approx(32768 / 65535 * 25 - 12.5)
    assert fb.v == pytest.approx(2048 / 4095 * 90 - 45)
    assert fb.t == pytest.approx(2048 / 4095 * 108 - 54)
    assert (fb.t_mos, fb.t_rotor) == (30, 28)


def test_feedback_clamps_values_and_temperatures():
    frame = P.encode_feedback(0x15, "DM4310", 5, 1, p=100.0, v=-100.0, t=1e9, t_mos=300, t_rotor=-5)
    fb = P.decode_feedback(frame, "DM4310")
    assert (fb.p, fb.v, fb.t, fb.t_mos, fb.t_rotor) == (12.5, -30.0, 10.0, 255, 0)


def test_feedback_with_an_unknown_code_keeps_the_code_and_counts_as_error():
    fb = P.decode_feedback(P.Frame(0x11, bytes([0x51, 0x80, 0, 0x80, 0x08, 0, 30, 30])), "DM8009")
    assert fb.state == 5 and not isinstance(fb.state, P.MotorState)
    assert fb.is_error
    assert P.describe_state(5) == "unknown state code (0x5)"


def test_feedback_decode_rejects_short_frames():
    with pytest.raises(P.FrameError):
        P.decode_feedback(P.Frame(0x11, b"\x01\x02\x03"), "DM8009")


# --- state codes --------------------------------------------------------------------------------


@pytest.mark.parametrize("code, text", STATE_TEXTS)
def test_every_state_code_has_its_description(code, text):
    state = P.MotorState(code)
    assert state.description == text
    assert P.describe_state(code) == f"{text} (0x{code:X})"
    assert state.is_error == (code not in (0, 1)) == P.state_is_error(code)


@pytest.mark.parametrize("code, text", STATE_TEXTS)
def test_fault_message_names_motor_type_id_and_code(code, text):
    joint3 = openarm_v10_motors()[2]
    assert fault_message(joint3, code) == f"joint3 (DM4340, id 0x03): {text} (0x{code:X})"


def test_fault_message_example_of_the_brief():
    joint3 = MotorConfig("joint3", "DM4340", 0x03, 0x13)
    assert fault_message(joint3, 0xB) == "joint3 (DM4340, id 0x03): MOS over-temperature (0xB)"


# --- special frames -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, last",
    [(P.enable_frame, 0xFC), (P.disable_frame, 0xFD), (P.set_zero_frame, 0xFE), (P.clear_error_frame, 0xFB)],
)
def test_special_frames(make, last):
    frame = make(0x04)
    assert frame == P.Frame(0x04, bytes([0xFF] * 7 + [last]))
    assert P.decode_special(frame) == last


def test_mit_commands_are_not_special_frames():
    assert P.decode_special(P.encode_mit_command(1, "DM4310", P.MitCommand())) is None
    assert P.decode_special(P.Frame(1, bytes([0xFF] * 7 + [0x00]))) is None


# --- system frames on 0x7FF ---------------------------------------------------------------------


def test_register_frames_by_hand():
    # read CTRL_MODE (10 = 0x0A) of motor 3: [lo, hi, 0x33, RID, 0, 0, 0, 0]
    assert P.encode_register_read(0x03, P.Register.CTRL_MODE) == P.Frame(0x7FF, bytes.fromhex("03 00 33 0A 00 00 00 00"))
    # write TIMEOUT (9) = 2000 = 0x000007D0 (uint32, little-endian) to motor 3
    assert P.encode_register_write(0x03, P.Register.TIMEOUT, 2000) == P.Frame(
        0x7FF, bytes.fromhex("03 00 55 09 D0 07 00 00")
    )
    # write TMAX (23 = 0x17) = 28.0: float32 0x41E00000, little-endian 00 00 E0 41
    assert P.encode_register_write(0x03, P.Register.TMAX, 28.0).data == bytes.fromhex("03 00 55 17 00 00 E0 41")
    assert P.encode_save(0x03) == P.Frame(0x7FF, bytes.fromhex("03 00 AA 01 00 00 00 00"))
    assert P.encode_refresh(0x03) == P.Frame(0x7FF, bytes.fromhex("03 00 CC 00 00 00 00 00"))
    # a target id above 0xFF spreads over D0 (low) and D1 (high)
    assert P.encode_refresh(0x123).data[:2] == bytes([0x23, 0x01])


def test_register_ids():
    assert (P.Register.MST_ID, P.Register.ESC_ID, P.Register.TIMEOUT, P.Register.CTRL_MODE) == (7, 8, 9, 10)
    assert (P.Register.PMAX, P.Register.VMAX, P.Register.TMAX, P.Register.CAN_BR) == (21, 22, 23, 35)
    assert (P.ControlMode.MIT, P.ControlMode.POS_VEL, P.ControlMode.VEL, P.ControlMode.FORCE_POS) == (1, 2, 3, 4)


@pytest.mark.parametrize(
    "register, value",
    [(P.Register.MST_ID, 0x11), (P.Register.TIMEOUT, 2**32 - 1), (P.Register.PMAX, 12.5), (P.Register.OT_VALUE, 80.0)],
)
def test_system_request_round_trip(register, value):
    req = P.decode_system_request(P.encode_register_write(0x06, register, value))
    assert (req.target_id, req.op, req.register, req.value) == (0x06, P.SystemOp.WRITE, register, value)
    assert type(req.value) is (int if register in P.UINT32_REGISTERS else float)
    read = P.decode_system_request(P.encode_register_read(0x06, register))
    assert (read.op, read.register, read.value) == (P.SystemOp.READ, register, None)


def test_register_values_are_checked():
    with pytest.raises(ValueError):
        P.register_value_to_bytes(P.Register.TIMEOUT, 1.5)
    with pytest.raises(ValueError):
        P.register_value_to_bytes(P.Register.TMAX, math.nan)
    assert P.register_value_to_bytes(P.Register.VMAX, 30) == struct.pack("<f", 30.0)


def test_register_reply_round_trip_and_recognition():
    reply = P.encode_register_reply(0x13, 0x03, P.SystemOp.READ, P.Register.TMAX, 28.0)
    assert reply == P.Frame(0x13, bytes.fromhex("03 00 33 17 00 00 E0 41"))
    assert P.decode_register_reply(reply) == P.RegisterReply(0x03, P.SystemOp.READ, 23, 28.0)
    assert P.is_register_reply(reply, 0x03, P.SystemOp.READ, P.Register.TMAX)
    assert not P.is_register_reply(reply, 0x04, P.SystemOp.READ, P.Register.TMAX)
    assert not P.is_register_reply(reply, 0x03, P.SystemOp.READ, P.Register.VMAX)
    # the request itself (on 0x7FF) is not a reply, although its first bytes look the same
    assert not P.is_register_reply(P.encode_register_read(0x03, 23), 0x03, P.SystemOp.READ, 23)
    assert P.looks_like_system_reply(reply, 0x03)
    # an ordinary feedback frame of motor 3 is not taken for a reply
    feedback = P.encode_feedback(0x13, "DM4340", 3, 1, 0.5, 0.0, 1.0, 30, 30)
    assert not P.looks_like_system_reply(feedback, 0x03)


def test_system_request_decode_rejects_other_frames():
    with pytest.raises(P.FrameError):
        P.decode_system_request(P.Frame(0x01, bytes(8)))
    with pytest.raises(P.FrameError):
        P.decode_system_request(P.Frame(0x7FF, bytes.fromhex("03 00 77 00")))


# --- Frame --------------------------------------------------------------------------------------


def test_frame_validates_and_is_immutable():
    frame = P.Frame(0x7FF, bytearray(b"\x01\x02"))
    assert frame.data == b"\x01\x02" and isinstance(frame.data, bytes)
    assert str(frame) == "7FF#01 02"
    with pytest.raises(ValueError):
        P.Frame(0x800, b"")
    with pytest.raises(ValueError):
        P.Frame(1, bytes(9))
    with pytest.raises(AttributeError):
        frame.arbitration_id = 1


def test_protocol_module_imports_no_io():
    import sys

    source = open(P.__file__).read()
    assert "import can" not in source and "from can" not in source
    assert "socket" not in source and "threading" not in source
    assert "can" not in (sys.modules.get("hw_core.can.protocol").__dict__)
