import dataclasses
import math
import re

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import (
    CompressedImage, EpisodeEvent, Header, JointState, Prediction, SchemaError, SystemStatus, TorqueCommand,
    decode_any,
)
from schemas.base import REGISTRY
from schemas.logform import log_records
from tests.strategies import messages

ALL_TYPES = sorted(REGISTRY.values(), key=lambda c: c.SCHEMA)


def joint_state(**over):
    fields = dict(role="leader", q=[0.1] * 8, dq=[0.0] * 8, tau=[0.5] * 8, tau_cmd=[0.0] * 8,
                  motor_state=[1] * 8, enabled=True)
    fields.update(over)
    return JointState(**fields)


def test_every_design_message_exists():
    names = {c.__name__ for c in ALL_TYPES}
    for required in ("JointState", "JointCommand", "TorqueCommand", "CompressedImage", "Tick",
                     "Prediction", "SystemStatus", "EpisodeEvent"):
        assert required in names


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip(cls, data):
    msg = data.draw(messages(cls))
    wire = msg.encode()
    body = {name: getattr(msg, name) for name in cls.FIELDS}
    body["_h"] = [cls.SCHEMA, cls.VERSION, msg.header.seq, msg.header.source, msg.header.stamp_ns]
    assert wire == msgpack.packb(body, use_bin_type=True)  # the wire form, byte for byte
    assert cls.decode(wire) == msg
    assert decode_any(wire) == msg


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None)
@given(payload=st.binary(max_size=512))
def test_arbitrary_bytes_decode_or_raise_schema_error(cls, payload):
    try:
        msg = cls.decode(payload)
    except SchemaError:
        return
    assert isinstance(msg, cls)


msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**64, 2**64 - 1) | st.floats() | st.text(max_size=10)
    | st.binary(max_size=10),
    lambda children: st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=8), children, max_size=6),
    max_leaves=30,
)


def _packable(value):
    try:
        return msgpack.packb(value, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return None


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None)
@given(value=msgpack_values, data=st.data())
def test_arbitrary_msgpack_values_decode_or_raise_schema_error(cls, value, data):
    # Also mutate a valid message, so that the checks past the header are exercised.
    valid = data.draw(messages(cls)).encode()
    body = msgpack.unpackb(valid, raw=False)
    key = data.draw(st.sampled_from(sorted(body)))
    body[key] = value
    for candidate in (value, body):
        payload = _packable(candidate)
        if payload is None:
            continue
        for decode in (cls.decode, decode_any):
            try:
                msg = decode(payload)
            except SchemaError:
                continue
            assert type(msg).SCHEMA in REGISTRY


def test_the_fast_number_check_lets_nothing_through_the_per_item_check_would_refuse():
    import numpy as np

    # Plain ints become floats; numpy items and arrays are accepted as before.
    assert joint_state(q=[0, 1, 2, 3, 4, 5, 6, 7]).q == (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
    assert joint_state(q=list(np.arange(8.0))).q[7] == 7.0 and joint_state(q=np.zeros(8)).q == (0.0,) * 8
    for bad, message in (([0.0] * 7 + [True], r"q\[7\]: expected a number, got bool"),
                         ([0.0] * 7 + ["1"], r"q\[7\]: expected a number, got str"),
                         ([0.0] * 6 + [math.nan, 0.0], r"q\[6\]: nan is not finite"),
                         ([0.0] * 6 + [-math.inf, 0.0], r"q\[6\]: -inf is not finite"),
                         ([math.inf, -math.inf] + [0.0] * 6, r"q\[0\]: inf is not finite"),
                         ([99.0] * 7 + [1e308], r"q\[7\]: 1e\+308 outside"),
                         ([0.0] * 7 + [100.5], r"q\[7\]: 100.5 outside \[-100.0, 100.0\]"),
                         ([0.0] * 7 + [10 ** 400], r"q\[7\]: an int of 1329 bits is beyond the range of a float")):
        with pytest.raises(SchemaError, match=message):
            joint_state(q=bad)
    with pytest.raises(SchemaError, match=r"motor_state\[2\]: expected an integer, got float"):
        joint_state(motor_state=[1, 1, 1.0, 1, 1, 1, 1, 1])
    with pytest.raises(SchemaError, match=r"motor_state\[0\]: 16 outside"):
        joint_state(motor_state=[16] + [1] * 7)


NUMBER_ITEMS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e308, 1e308),
                         st.integers(-10**20, 10**20), st.integers(10**308, 10**320), st.booleans(), st.sampled_from([math.inf, -math.inf, math.nan]))


@given(st.lists(NUMBER_ITEMS, min_size=8, max_size=8))
@settings(max_examples=300, deadline=None)
def test_the_fast_number_check_and_the_per_item_check_agree_on_anything(items):
    from schemas.base import Floats

    spec = Floats(8, -1000.0, 1000.0)

    def per_item():
        return tuple(spec.item.check(f"tau[{i}]", v) for i, v in enumerate(items))

    try:
        expected = per_item()
    except SchemaError:
        with pytest.raises(SchemaError):   # a SchemaError, never another exception type
            spec.check("tau", items)
        return
    assert spec.check("tau", items) == expected


def test_a_stamped_message_is_the_same_message_under_its_new_header():
    from schemas.base import Header

    msg = joint_state(q=[0.5] * 8)
    stamped = msg.with_header(Header(seq=7, source="leader", stamp_ns=123))
    assert stamped.header.seq == 7 and msg.header.seq == 0          # the original keeps its own
    assert stamped == dataclasses.replace(msg, header=stamped.header)
    assert type(stamped).decode(stamped.encode()) == stamped
    with pytest.raises(SchemaError, match="header: expected a Header"):
        msg.with_header({"seq": 1})
    with pytest.raises(dataclasses.FrozenInstanceError):
        stamped.q = (0.0,) * 8                                     # as immutable as any message


def test_validation_rejects_bad_values_with_the_field_named():
    with pytest.raises(SchemaError, match=r"q\[3\]: nan is not finite"):
        joint_state(q=[0, 0, 0, math.nan, 0, 0, 0, 0])
    with pytest.raises(SchemaError, match="tau: expected 8 values, got 7"):
        joint_state(tau=[0.0] * 7)
    with pytest.raises(SchemaError, match="inf is not finite"):
        TorqueCommand(tau=[math.inf] + [0.0] * 7, step=0, feedback_on=True)
    with pytest.raises(SchemaError, match="role"):
        joint_state(role="elbow")
    with pytest.raises(SchemaError, match="equal lengths"):
        SystemStatus(mode="RUN", reason="", step=0, tick_rate_hz=10, deadline_misses=0,
                     consecutive_misses=0, latency_p50_ms=1, latency_p99_ms=2, feedback_enabled=True,
                     process_names=["a", "b"], process_alive=[True], process_restarts=[0, 0])


def test_numpy_arrays_are_accepted_and_stored_as_tuples():
    m = joint_state(q=np.arange(8) * 0.1)
    assert m.q == tuple(float(x) for x in np.arange(8) * 0.1)
    assert JointState.decode(m.encode()) == m


def test_wrong_type_on_the_wire_is_rejected():
    wire = joint_state().encode()
    with pytest.raises(SchemaError, match="expected hw.TorqueCommand"):
        TorqueCommand.decode(wire)


def test_unknown_and_missing_fields_are_rejected():
    body = msgpack.unpackb(joint_state().encode(), raw=False)
    body["extra"] = 1
    with pytest.raises(SchemaError, match="unknown"):
        JointState.decode(msgpack.packb(body))
    del body["extra"], body["q"]
    with pytest.raises(SchemaError, match="missing"):
        JointState.decode(msgpack.packb(body))


def test_header_is_carried():
    m = joint_state().with_header(Header(seq=7, source="arm_can", stamp_ns=123))
    back = JointState.decode(m.encode())
    assert (back.header.seq, back.header.source, back.header.stamp_ns) == (7, "arm_can", 123)


def test_log_form_images_are_foxglove_compressed_images():
    img = CompressedImage(camera="head", format="jpeg", width=4, height=4, frame_index=0,
                          data=b"\xff\xd8jpeg", header=Header(stamp_ns=1_500_000_000))
    (rec,) = log_records("/camera/head/image", img)
    assert rec.schema_name == "foxglove.CompressedImage"
    assert rec.body["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert rec.body["format"] == "jpeg"

    pred = Prediction(step=3, frame_format="jpeg", width=4, height=4, frame=b"\xff\xd8",
                      tau_hat=[1.0] * 8, action=[0.0] * 8, latency_ms=2.0, predictor="replay",
                      model_id="m")
    json_rec, frame_rec = log_records("/world/prediction", pred)
    assert json_rec.schema_name == "hw.Prediction" and json_rec.body["tau_hat"] == [1.0] * 8
    assert frame_rec.topic == "/world/prediction/frame"
    assert frame_rec.schema_name == "foxglove.CompressedImage"
    assert json_rec.json_schema["properties"]["frame"]["contentEncoding"] == "base64"


@pytest.mark.parametrize("name", ["../../etc/cron.d/x", "/tmp/evil", ".hidden", "a b", "ü", "x\x00y", "a/b"])
def test_an_episode_name_cannot_smuggle_a_path(name):
    # The logger writes <out>/<episode>.mcap: a name from the network must not leave <out>.
    with pytest.raises(SchemaError, match="episode"):
        EpisodeEvent(kind="start", episode=name, note="")
    assert EpisodeEvent(kind="start", episode="demo_a-1.2", note="").episode == "demo_a-1.2"


# The compiled decode path (schemas/base.py `_wire_decoder`) must accept nothing the
# reference (`from_wire`) refuses, and decode what it accepts to the same message.
def _compiled(cls, payload):
    from schemas.base import _from_decoded
    try:
        return _from_decoded(cls, cls.WIRE_DECODER.decode(payload))
    except Exception:  # refused (msgspec's errors, a bad key's UnicodeDecodeError, …)
        return None


def _reference(cls, payload):
    from schemas.base import _unpack, from_wire
    try:
        return from_wire(cls, _unpack(payload))
    except SchemaError:
        return None


def test_every_message_type_has_a_compiled_decoder():
    assert [c.__name__ for c in ALL_TYPES if c.WIRE_DECODER is None] == []


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None)
@given(value=msgpack_values, data=st.data())
def test_the_compiled_decoder_accepts_only_what_the_reference_accepts(cls, value, data):
    msg = data.draw(messages(cls))
    valid = msg.encode()
    assert _compiled(cls, valid) == msg == _reference(cls, valid)
    body = msgpack.unpackb(valid, raw=False)
    key = data.draw(st.sampled_from(sorted(body)))
    if key == "_h":  # the header's items one by one, too
        header = list(body["_h"])
        header[data.draw(st.integers(0, 4))] = value
        body["_h"] = header
    else:
        body[key] = value
    for candidate in (value, body):
        payload = _packable(candidate)
        if payload is None:
            continue
        compiled = _compiled(cls, payload)
        if compiled is not None:
            assert compiled == _reference(cls, payload)
            assert cls.decode(payload) == compiled


def test_near_misses_take_the_reference_path_and_its_message():
    base = msgpack.unpackb(joint_state().encode(), raw=False)
    cases = {
        "q": ([0.0] * 7 + [float("nan")], "q[7]"), "dq": ([0.0] * 7, "dq: expected 8 values"),
        "motor_state": ([True] * 8, "motor_state[0]"), "enabled": (1, "enabled: expected a bool"),
        "role": ("leaderx", "role: 'leaderx' is not one of"),
        "_h": (["hw.JointState", 2, 0, "", 0], "expected hw.JointState v1"),
    }
    for key, (value, says) in cases.items():
        payload = msgpack.packb({**base, key: value}, use_bin_type=True)
        assert _compiled(JointState, payload) is None
        with pytest.raises(SchemaError, match=re.escape(says)):
            JointState.decode(payload)


def test_subclasses_of_str_and_bytes_are_stored_as_the_built_in_types():
    event = EpisodeEvent(kind="start", episode="", note=np.str_("hi"))
    assert type(event.note) is str
    assert EpisodeEvent.decode(event.encode()) == event

    class Tagged(bytes):
        pass

    image = CompressedImage(camera="head", format="jpeg", width=1, height=1, frame_index=0, data=Tagged(b"\xff"))
    assert type(image.data) is bytes
    assert CompressedImage.decode(image.encode()) == image
