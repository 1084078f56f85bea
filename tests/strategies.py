"""Hypothesis strategies for valid messages, derived from the schemas' own field specs."""

import math

from hypothesis import strategies as st

from schemas import Header
from schemas.base import Bool, Bytes, Float, Int, ListOf, Str


def for_spec(spec):
    if isinstance(spec, Float):
        lo = spec.lo if math.isfinite(spec.lo) else -1e12
        hi = spec.hi if math.isfinite(spec.hi) else 1e12
        return st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    if isinstance(spec, Int):
        return st.integers(spec.lo, spec.hi)
    if isinstance(spec, Bool):
        return st.booleans()
    if isinstance(spec, Str):
        if spec.choices is not None:
            return st.sampled_from(spec.choices)
        return st.text(max_size=min(spec.max_len, 40))
    if isinstance(spec, Bytes):
        return st.binary(min_size=1, max_size=256)
    if isinstance(spec, ListOf):
        item = for_spec(spec.item)
        if spec.length is not None:
            return st.lists(item, min_size=spec.length, max_size=spec.length)
        return st.lists(item, max_size=min(spec.max_len, 8))
    raise TypeError(spec)


headers = st.builds(Header, seq=st.integers(0, 2**63 - 1), source=st.text(max_size=64),
                    stamp_ns=st.integers(0, 2**63 - 1))


def messages(cls):
    fields = {name: for_spec(spec) for name, spec in cls.FIELDS.items()}
    if cls.__name__ == "SystemStatus":  # its parallel lists share one length
        return st.integers(0, 6).flatmap(lambda n: st.builds(
            cls, header=headers,
            **{**fields,
               "process_names": st.lists(st.text(max_size=20), min_size=n, max_size=n),
               "process_alive": st.lists(st.booleans(), min_size=n, max_size=n),
               "process_restarts": st.lists(st.integers(0, 10**9), min_size=n, max_size=n)}))
    if cls.__name__ == "EpisodeEvent":  # its name becomes a file name: a safe one, or ""
        from schemas.messages import EPISODE_NAME

        name = st.just("") | st.from_regex(EPISODE_NAME, fullmatch=True).filter(lambda n: len(n) <= 128)
        return st.builds(cls, header=headers, **{**fields, "episode": name})
    if cls.__name__ == "ObjectState":  # 7 pose numbers per name, one value per value name
        pose = st.floats(-1e3, 1e3, allow_nan=False)
        return st.tuples(st.integers(0, 4), st.integers(0, 4)).flatmap(lambda nm: st.builds(
            cls, header=headers,
            **{**fields,
               "names": st.lists(st.text(max_size=20), min_size=nm[0], max_size=nm[0]),
               "poses": st.lists(pose, min_size=7 * nm[0], max_size=7 * nm[0]),
               "value_names": st.lists(st.text(max_size=20), min_size=nm[1], max_size=nm[1]),
               "values": st.lists(st.floats(-1e9, 1e9, allow_nan=False), min_size=nm[1], max_size=nm[1])}))
    return st.builds(cls, header=headers, **fields)
