"""Shared test helpers: free loopback ports, bounded waits."""

import time

from hw_core.ports import free_port  # noqa: F401  (tests import it from here)


def wait_for(predicate, timeout_s: float, interval_s: float = 0.02):
    """Poll `predicate` until it returns a truthy value or the time runs out."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value or time.monotonic() >= deadline:
            return value
        time.sleep(interval_s)


def write_replay_episode(path, steps: int = 40, rate_hz: float = 10.0):
    """A recorded episode for the replay predictor, written with the project's own writer:
    test-pattern frames and follower torques tau_j(k) = 0.1·j + 0.01·k."""
    from hw_core.camera import TestPattern, encode_jpeg
    from hw_core.data.episode_writer import EpisodeWriter
    from schemas import CompressedImage, Header, JointState
    from schemas.logform import log_records

    pattern = TestPattern(64, 64)
    t0 = 1_700_000_000_000_000_000
    period = int(1e9 / rate_hz)
    with EpisodeWriter(path, {"task": "test"}) as writer:
        for k in range(steps):
            t = t0 + k * period
            image = CompressedImage(camera="head", format="jpeg", width=64, height=64, frame_index=k,
                                    data=encode_jpeg(pattern.read(k), 64, 64, 80),
                                    header=Header(seq=k, source="camera", stamp_ns=t))
            state = JointState(role="follower", q=[0.0] * 8, dq=[0.0] * 8,
                               tau=[0.1 * j + 0.01 * k for j in range(8)], tau_cmd=[0.0] * 8,
                               motor_state=[1] * 8, enabled=True,
                               header=Header(seq=k, source="follower", stamp_ns=t))
            for topic, msg in (("/camera/head/image", image), ("/follower/state", state)):
                for record in log_records(topic, msg):
                    writer.write(record, log_time_ns=t, publish_time_ns=t)
    return path
