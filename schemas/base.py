"""The machinery every message shares: field specs, the header, the msgpack wire form,
validation, the JSON log form and its JSON Schema.

A message is a frozen dataclass whose fields are annotated with a spec:

    @message("hw.Tick", 1)
    class Tick:
        step: Annotated[int, Int(0, MAX_U63)]

Construction validates and normalises (lists and arrays become tuples of floats), so an
invalid message cannot exist in memory, and decoding raises `SchemaError` on anything that
is not exactly a valid message of the expected type.

Decoding and encoding run compiled (msgspec, a Struct per type built from the same specs,
`Spec.wire_type`); `from_wire` is the reference every refusal goes through, so what a
message says when it is refused is said once, here in Python.
"""

from __future__ import annotations

import base64
import dataclasses
import math
import typing
from dataclasses import dataclass, field
from typing import Any, Annotated, ClassVar

import msgpack
import msgspec

MAX_U63 = 2**63 - 1
MAX_PAYLOAD_BYTES = 16 * 1024 * 1024  # a JPEG frame at 4K is well under this


class SchemaError(ValueError):
    """A message that is malformed: wrong type, length, range, or not finite."""


# ----------------------------------------------------------------------------- specs
class Spec:
    """How one field is checked, normalised and described in JSON Schema."""

    def check(self, name: str, value: Any) -> Any:
        raise NotImplementedError

    def json_schema(self) -> dict:
        raise NotImplementedError

    def to_json(self, value: Any) -> Any:
        return value

    def wire_type(self) -> Any:
        """The msgspec type that accepts on the wire what `check` accepts, or stricter, and
        decodes it to what `check` returns (see `_wire_decoder`); None: no fast path."""
        return None


# The largest finite float: bounds that refuse inf and NaN (as `Float.check` does) where a
# field itself has none.
_FLOAT_MAX = 1.7976931348623157e308


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Float(Spec):
    lo: float = -math.inf
    hi: float = math.inf

    def check(self, name, value):
        if not _is_number(value):
            raise SchemaError(f"{name}: expected a number, got {type(value).__name__}")
        try:
            value = float(value)
        except OverflowError:  # an int beyond every float
            raise SchemaError(f"{name}: an int of {value.bit_length()} bits is beyond the range of a float") from None
        if not math.isfinite(value):
            raise SchemaError(f"{name}: {value} is not finite")
        if not self.lo <= value <= self.hi:
            raise SchemaError(f"{name}: {value} outside [{self.lo}, {self.hi}]")
        return value

    def json_schema(self):
        return {"type": "number"}

    def wire_type(self):
        return Annotated[float, msgspec.Meta(ge=max(self.lo, -_FLOAT_MAX), le=min(self.hi, _FLOAT_MAX))]


@dataclass(frozen=True)
class Int(Spec):
    lo: int = 0
    hi: int = MAX_U63

    def check(self, name, value):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SchemaError(f"{name}: expected an integer, got {type(value).__name__}")
        if not self.lo <= value <= self.hi:
            raise SchemaError(f"{name}: {value} outside [{self.lo}, {self.hi}]")
        return int(value)

    def json_schema(self):
        return {"type": "integer"}

    def wire_type(self):
        return Annotated[int, msgspec.Meta(ge=self.lo, le=self.hi)]


@dataclass(frozen=True)
class Bool(Spec):
    def check(self, name, value):
        if not isinstance(value, bool):
            raise SchemaError(f"{name}: expected a bool, got {type(value).__name__}")
        return value

    def json_schema(self):
        return {"type": "boolean"}

    def wire_type(self):
        return bool


@dataclass(frozen=True)
class Str(Spec):
    max_len: int = 256
    choices: tuple[str, ...] | None = None

    def check(self, name, value):
        if not isinstance(value, str):
            raise SchemaError(f"{name}: expected a string, got {type(value).__name__}")
        if len(value) > self.max_len:
            raise SchemaError(f"{name}: longer than {self.max_len} characters")
        if self.choices is not None and value not in self.choices:
            raise SchemaError(f"{name}: {value!r} is not one of {list(self.choices)}")
        return value if type(value) is str else str(value)  # a subclass (numpy.str_, …) as a plain str

    def json_schema(self):
        schema = {"type": "string"}
        if self.choices is not None:
            schema["enum"] = list(self.choices)
        return schema

    def wire_type(self):
        if self.choices is None:
            return Annotated[str, msgspec.Meta(max_length=self.max_len)]
        allowed = tuple(c for c in self.choices if len(c) <= self.max_len)
        return typing.Literal[allowed] if allowed else None


@dataclass(frozen=True)
class Bytes(Spec):
    max_len: int = MAX_PAYLOAD_BYTES

    def check(self, name, value):
        if isinstance(value, (bytearray, memoryview)) or (isinstance(value, bytes) and type(value) is not bytes):
            value = bytes(value)  # and a subclass of bytes as plain bytes
        if not isinstance(value, bytes):
            raise SchemaError(f"{name}: expected bytes, got {type(value).__name__}")
        if len(value) > self.max_len:
            raise SchemaError(f"{name}: {len(value)} bytes, more than {self.max_len}")
        return value

    def json_schema(self):
        return {"type": "string", "contentEncoding": "base64"}

    def wire_type(self):
        return Annotated[bytes, msgspec.Meta(max_length=self.max_len)]

    def to_json(self, value):
        return base64.b64encode(value).decode("ascii")


@dataclass(frozen=True)
class ListOf(Spec):
    """A tuple of items of one spec, of exactly `length` items or at most `max_len`."""

    item: Spec
    length: int | None = None
    max_len: int = 64

    def check(self, name, value):
        if hasattr(value, "tolist") and not isinstance(value, (bytes, str)):
            value = value.tolist()  # numpy arrays
        if not isinstance(value, (list, tuple)):
            raise SchemaError(f"{name}: expected a list, got {type(value).__name__}")
        if self.length is not None and len(value) != self.length:
            raise SchemaError(f"{name}: expected {self.length} values, got {len(value)}")
        if len(value) > self.max_len:
            raise SchemaError(f"{name}: more than {self.max_len} values")
        fast = self._check_numbers(value)
        if fast is not None:
            return fast
        return tuple(self.item.check(f"{name}[{i}]", v) for i, v in enumerate(value))

    def _check_numbers(self, value) -> tuple | None:
        """The common case at a fraction of the per-item cost (a joint state is 40 numbers,
        checked at every hop): plain floats or ints, all finite and in range, as the item's
        own check would return them. None: let the per-item check decide and name the culprit."""
        item = self.item
        if type(item) is Float:
            if not _PLAIN_NUMBERS.issuperset(map(type, value)):  # no bool, str, numpy scalar …
                return None
            try:
                out = tuple(map(float, value))
            except OverflowError:
                return None
            # sum(), not math.fsum(): it never raises (an inf or nan sum sends the list to the
            # per-item check, which raises SchemaError as every receive path expects).
            if out and not (math.isfinite(sum(out)) and item.lo <= min(out) and max(out) <= item.hi):
                return None
            return out
        if type(item) is Int:
            if not _PLAIN_INTS.issuperset(map(type, value)):
                return None
            if value and not (item.lo <= min(value) and max(value) <= item.hi):
                return None
            return tuple(value)
        return None

    def json_schema(self):
        schema = {"type": "array", "items": self.item.json_schema()}
        if self.length is not None:
            schema["minItems"] = schema["maxItems"] = self.length
        return schema

    def to_json(self, value):
        return [self.item.to_json(v) for v in value]

    def wire_type(self):
        item = self.item.wire_type()
        if item is None:
            return None
        if self.length is not None and self.length > self.max_len:
            return None  # `check` refuses every value
        longest = self.max_len if self.length is None else self.length
        return Annotated[tuple[item, ...], msgspec.Meta(min_length=self.length or 0, max_length=longest)]


_PLAIN_NUMBERS = frozenset((float, int))
_PLAIN_INTS = frozenset((int,))


def Floats(length: int, lo: float = -math.inf, hi: float = math.inf) -> ListOf:
    return ListOf(Float(lo, hi), length=length, max_len=length)


# ----------------------------------------------------------------------------- header
@dataclass(frozen=True)
class Header:
    """Who sent a message, its place in the sender's sequence, and when (ns, wall clock)."""

    seq: int = 0
    source: str = ""
    stamp_ns: int = 0

    SPECS: ClassVar[dict[str, Spec]] = {
        "seq": Int(0, MAX_U63),
        "source": Str(64),
        "stamp_ns": Int(0, MAX_U63),
    }

    def __post_init__(self):
        for name, spec in self.SPECS.items():
            object.__setattr__(self, name, spec.check(f"header.{name}", getattr(self, name)))

    @classmethod
    def of_checked(cls, seq: int, source: str, stamp_ns: int) -> "Header":
        """A header of values already known to pass SPECS (a decoded wire header; a
        publisher's own count, checked name and clock), made without checking them again."""
        header = object.__new__(cls)
        header.__dict__.update(seq=seq, source=source, stamp_ns=stamp_ns)
        return header


# ----------------------------------------------------------------------------- messages
REGISTRY: dict[str, type] = {}


class Message:
    """Base of every message type; see `message` for how a class becomes one."""

    SCHEMA: ClassVar[str]
    VERSION: ClassVar[int]
    FIELDS: ClassVar[dict[str, Spec]]
    WIRE_DECODER: ClassVar[Any]  # the compiled decoder of its wire form (None: the reference only)
    header: Header

    def __post_init__(self):
        if not isinstance(self.header, Header):
            raise SchemaError("header: expected a Header")
        for name, spec in self.FIELDS.items():
            object.__setattr__(self, name, spec.check(name, getattr(self, name)))
        self.validate()

    def validate(self) -> None:
        """Cross-field checks of a message type (equal lengths, …); raise SchemaError."""

    def encode(self) -> bytes:
        body = {name: getattr(self, name) for name in self.FIELDS}
        h = self.header
        body["_h"] = [self.SCHEMA, self.VERSION, h.seq, h.source, h.stamp_ns]
        return _ENCODER.encode(body)  # the bytes msgpack.packb(body, use_bin_type=True) makes, faster

    @classmethod
    def decode(cls, payload: bytes):
        """bytes → message of exactly this type, or SchemaError.

        A valid message takes the compiled path (`_wire_decoder`, ~3 × faster: decoding is
        most of a hop's own cost); anything it refuses goes through `from_wire`, the
        reference, which says what is wrong (or, where the compiled path is stricter, accepts)."""
        if cls.WIRE_DECODER is not None and isinstance(payload, (bytes, bytearray, memoryview)) \
                and len(payload) <= MAX_PAYLOAD_BYTES + 4096:
            try:
                wire = cls.WIRE_DECODER.decode(payload)
            except Exception:  # msgspec's own errors, and e.g. UnicodeDecodeError on a bad key
                pass
            else:
                return _from_decoded(cls, wire)
        return from_wire(cls, _unpack(payload))

    def with_header(self, header: Header):
        """The same message under another header (a publisher stamps every message it sends).
        Its fields were checked when it was made and cannot change since (tuples, bytes,
        strings in a frozen dataclass), so they are not checked again: a fresh check cost
        ~30 µs per joint state, at every hop."""
        if not isinstance(header, Header):
            raise SchemaError("header: expected a Header")
        stamped = object.__new__(type(self))
        stamped.__dict__.update(self.__dict__)
        object.__setattr__(stamped, "header", header)
        return stamped

    # ---- the JSON log form (MCAP "json" encoding with a JSON Schema, readable by Foxglove)
    def to_json(self) -> dict:
        out = {"header": dataclasses.asdict(self.header)}
        for name, spec in self.FIELDS.items():
            out[name] = spec.to_json(getattr(self, name))
        return out

    @classmethod
    def json_schema(cls) -> dict:
        return {
            "title": cls.SCHEMA,
            "type": "object",
            "properties": {
                "header": {
                    "type": "object",
                    "properties": {n: s.json_schema() for n, s in Header.SPECS.items()},
                },
                **{name: spec.json_schema() for name, spec in cls.FIELDS.items()},
            },
        }


def _unpack(payload: Any) -> Any:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise SchemaError(f"payload: expected bytes, got {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD_BYTES + 4096:
        raise SchemaError(f"payload: {len(payload)} bytes is too large")
    try:
        return msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises a zoo of types on garbage; one error type out
        raise SchemaError(f"payload: not valid msgpack ({type(exc).__name__}: {exc})") from None


def _header_of(obj: Any) -> tuple[str, int, list]:
    if not isinstance(obj, dict):
        raise SchemaError(f"message: expected a map, got {type(obj).__name__}")
    h = obj.get("_h")
    if not isinstance(h, list) or len(h) != 5:
        raise SchemaError("header: missing or not a list of 5 values")
    schema, version = h[0], h[1]
    if not isinstance(schema, str) or isinstance(version, bool) or not isinstance(version, int):
        raise SchemaError("header: schema name must be a string and version an integer")
    return schema, version, h


def from_wire(cls: type, obj: Any):
    schema, version, h = _header_of(obj)
    if schema != cls.SCHEMA or version != cls.VERSION:
        raise SchemaError(f"header: got {schema} v{version}, expected {cls.SCHEMA} v{cls.VERSION}")
    expected = set(cls.FIELDS) | {"_h"}
    if set(obj) != expected:
        missing, extra = expected - set(obj), set(obj) - expected
        raise SchemaError(f"{cls.SCHEMA}: missing fields {sorted(missing)}, unknown {sorted(map(str, extra))}")
    header = Header(seq=h[2], source=h[3], stamp_ns=h[4])
    return cls(header=header, **{name: obj[name] for name in cls.FIELDS})


# ----------------------------------------------------------------------------- compiled decode
# Each message type's wire form as a msgspec Struct, built from its field specs
# (`Spec.wire_type`): msgspec checks types, ranges and lengths in C. It accepts exactly what
# `from_wire` accepts, or less (tests/test_schemas.py holds the two to that).
_ENCODER = msgspec.msgpack.Encoder()
_WIRE_HEADER_FIELD = "wire_header_"  # the Struct's name for "_h" (no message field is so named)


def _wire_decoder(cls: type):
    """A msgspec decoder of `cls`'s wire form, or None where a spec has no wire type (made
    once per type, by `message`)."""
    fields = []
    for name, spec in cls.FIELDS.items():
        wire_type = spec.wire_type()
        if wire_type is None or name == _WIRE_HEADER_FIELD:
            return None
        fields.append((name, wire_type))
    header = tuple[typing.Literal[cls.SCHEMA], typing.Literal[cls.VERSION],
                   Header.SPECS["seq"].wire_type(), Header.SPECS["source"].wire_type(),
                   Header.SPECS["stamp_ns"].wire_type()]
    fields.append((_WIRE_HEADER_FIELD, header, msgspec.field(name="_h")))
    struct = msgspec.defstruct(f"{cls.__name__}Wire", fields, forbid_unknown_fields=True)
    return msgspec.msgpack.Decoder(struct)


def _from_decoded(cls: type, wire) -> "Message":
    """The message of a decoded wire Struct. Its fields passed the checks their specs make
    (as the wire types), so they are set without checking again; the type's own cross-field
    `validate` still runs."""
    h = getattr(wire, _WIRE_HEADER_FIELD)
    header = Header.of_checked(h[2], h[3], h[4])
    msg = object.__new__(cls)
    values = msg.__dict__
    for name in cls.FIELDS:
        values[name] = getattr(wire, name)
    values["header"] = header
    msg.validate()
    return msg


def decode_any(payload: bytes) -> Message:
    """Decode a message of any registered type (the logger and tools use this)."""
    obj = _unpack(payload)
    schema, _, _ = _header_of(obj)
    cls = REGISTRY.get(schema)
    if cls is None:
        raise SchemaError(f"header: unknown schema {schema!r}")
    return from_wire(cls, obj)


def message(schema: str, version: int):
    """Class decorator: a frozen, keyword-only dataclass whose annotated specs are checked."""

    def wrap(cls):
        if not issubclass(cls, Message):
            raise TypeError(f"{cls.__name__} must derive from Message")
        cls.__annotations__["header"] = Header
        cls.header = field(default_factory=Header)
        cls = dataclass(frozen=True, kw_only=True)(cls)
        hints = typing.get_type_hints(cls, include_extras=True)
        specs = {}
        for f in dataclasses.fields(cls):
            if f.name == "header":
                continue
            meta = [m for m in getattr(hints[f.name], "__metadata__", ()) if isinstance(m, Spec)]
            if len(meta) != 1:
                raise TypeError(f"{cls.__name__}.{f.name} needs exactly one Spec annotation")
            specs[f.name] = meta[0]
        cls.SCHEMA, cls.VERSION, cls.FIELDS = schema, version, specs
        cls.WIRE_DECODER = _wire_decoder(cls)
        if schema in REGISTRY:
            raise TypeError(f"schema {schema} defined twice")
        REGISTRY[schema] = cls
        return cls

    return wrap


__all__ = [
    "Annotated", "Bool", "Bytes", "Float", "Floats", "Header", "Int", "ListOf", "MAX_U63",
    "Message", "REGISTRY", "SchemaError", "Spec", "Str", "decode_any", "message",
]
