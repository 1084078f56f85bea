"""The allowed range of every numeric, safety-relevant task config key (used by config.py).

A value outside its range stops the run with one line naming the file, the key and the
range, e.g.
  configs/tasks/demo.toml: [haptics] rate_limit_nm_per_s: -5 is outside the allowed range (0, 200] N·m/s
The ranges are documented in docs/haptics.md ("Allowed values"); why each bound is where it
is, is said beside it here. Besides single keys, the clamps must be ordered
  [safety] torque_clamp_nm ≤ [safety] wire_clamp_nm ≤ the leader motor type's maximum torque
(the Damiao motor table in hw_core/can/protocol.py), joint by joint.

Pure: imports neither zenoh nor python-can.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hw_core.can.motor import OPENARM_V10_NAMES, OPENARM_V10_TYPES
from hw_core.can.protocol import KD_MAX, KP_MAX, motor_type

# Two heartbeat periods (hw_core/runtime.py HEARTBEAT_PERIOD_S = 0.1 s): a shorter timeout
# would call a healthy process hung.
MIN_HEARTBEAT_TIMEOUT_MS = 200.0


@dataclass(frozen=True)
class Range:
    low: float
    high: float
    unit: str = ""
    low_open: bool = False   # (low, high]: low itself is not allowed

    def allows(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        above_low = value > self.low if self.low_open else value >= self.low
        return above_low and value <= self.high

    def __str__(self) -> str:
        text = f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"
        return f"{text} {self.unit}".rstrip()


# (section, key) → allowed range. Lists are checked element by element.
RANGES: dict[tuple[str, str], Range] = {
    # How fast the world steps and the status goes out.
    ("rig", "status_rate_hz"): Range(2.0, 200.0, "Hz"),              # the design: status ≥ 2 Hz
    ("rig", "realtime_priority"): Range(0, 98),                      # SCHED_FIFO 1–98 (99 is the kernel's own), 0 off
    # Safety: deadlines, staleness, liveness.
    ("safety", "staleness_ms"): Range(0.0, 100.0, "ms", low_open=True),  # beyond one 10 Hz step a torque is not feedback
    ("safety", "degraded_after_misses"): Range(1, 10),               # ≤ 1 s of misses at 10 Hz before DEGRADED
    ("safety", "recover_after_ok"): Range(1, 100),
    ("safety", "safe_after_degraded_s"): Range(0.0, 5.0, "s", low_open=True),  # misses go on: SAFE within 5 s
    ("safety", "heartbeat_timeout_ms"): Range(MIN_HEARTBEAT_TIMEOUT_MS, 2000.0, "ms"),  # a hung process is SAFE within 2 s
    ("safety", "startup_grace_s"): Range(0.0, 600.0, "s"),
    ("safety", "status_timeout_ms"): Range(0.0, 1000.0, "ms", low_open=True),  # arm_can renders feedback ≤ 1 s on an old status
    # The haptic stage.
    ("haptics", "rate_hz"): Range(100.0, 1000.0, "Hz"),             # the design: TorqueCommand ≥ 200 Hz; 100 still smooth
    ("haptics", "gain"): Range(0.0, 2.0),                           # < 0 flips the force (pushes into contact)
    ("haptics", "rate_limit_nm_per_s"): Range(0.0, 200.0, "N·m/s", low_open=True),  # ≤ 1 N·m per 5 ms step
    ("haptics", "fade_s"): Range(0.02, 0.5, "s"),                   # > 0: no step to zero; ≤ 0.5 s of stale force
    ("haptics", "lowpass_cutoff_hz"): Range(0.0, 500.0, "Hz", low_open=True),
    ("haptics", "kalman_process_var"): Range(0.0, 1e6, low_open=True),
    ("haptics", "kalman_measurement_var"): Range(0.0, 1e6, low_open=True),
    ("haptics", "realtime_priority"): Range(0, 98),                 # SCHED_FIFO 1–98, 0 off
    # Logging: the design flushes MCAP chunks at least once a second.
    ("logger", "flush_interval_s"): Range(0.0, 1.0, "s", low_open=True),
    # Transport: a silent peer is dropped after its lease.
    ("transport", "lease_ms"): Range(500, 10_000, "ms"),
    # A policy's command: at most 0.5 rad per 10 Hz step (5 rad/s, above the follower's 3 rad/s guard).
    ("policy", "max_step_rad"): Range(0.0, 0.5, "rad", low_open=True),
    ("policy", "threads"): Range(1, 64),
    # The test world: a wall beyond this is a step no filter renders smoothly.
    ("inference.virtual_wall", "stiffness_nm_per_rad"): Range(0.0, 500.0, "N·m/rad"),
}

# Keys of each arm ([leader] and [follower]); the per-joint velocity limits are also bounded by
# each joint's motor type (see check_ranges).
ARM_RANGES: dict[str, Range] = {
    "loop_hz": Range(100.0, 2000.0, "Hz"),                          # the CAN loop: ≥ 100 Hz
    "realtime_priority": Range(0, 98),                              # SCHED_FIFO 1–98, 0 off
    "publish_hz": Range(0.0, 2000.0, "Hz", low_open=True),
    "bitrate": Range(0, 10_000_000, "bit/s", low_open=True),
    "data_bitrate": Range(0, 10_000_000, "bit/s", low_open=True),
    "motor_command_timeout_ms": Range(10.0, 1000.0, "ms"),          # motors drop out ≤ 1 s after the host dies
    "motor_late_limit": Range(1, 100, "of the last 100 commands"),  # hw_core/can/bus.py ArmConfig.late_window
    "ramp_s": Range(0.0, 5.0, "s"),
    "velocity_limit_rad_s": Range(0.0, math.inf, "rad/s", low_open=True),
    "kp": Range(0.0, KP_MAX, "N·m/rad"),                            # the MIT frame's range
    "kd": Range(0.0, KD_MAX, "N·m·s/rad"),
    "max_speed_rad_s": Range(0.0, math.inf, "rad/s", low_open=True),
    "command_timeout_ms": Range(10.0, 1000.0, "ms"),                # follower holds position ≤ 1 s after commands stop
}
ARM_SUBSECTION_RANGES: dict[tuple[str, str], Range] = {
    ("wall", "stiffness_nm_per_rad"): Range(0.0, 1e5, "N·m/rad"),
    ("fault", "after_s"): Range(0.0, 3600.0, "s"),
    # A stall of the slow_loop drill: a slow loop, not a hung one (heartbeats every 100 ms go on).
    ("fault", "stall_ms"): Range(0.0, 100.0, "ms", low_open=True),
}
# [leader]/[follower] min_loop_hz: 0 (automatic) or in [MIN_LOOP_HZ, MIN_LOOP_SHARE × loop_hz].
# Below 50 Hz the wire torque moves in 20 ms steps: no longer force feedback; a limit at the
# rate itself would trip on the loop's jitter.
MIN_LOOP_HZ = 50.0
MIN_LOOP_SHARE = 0.9
# Per-joint arm keys bounded by the joint's motor type (rad/s): the MIT mapping's velocity range.
VELOCITY_KEYS = ("velocity_limit_rad_s", "max_speed_rad_s")


def _key(section: str, key: str, index: int | None = None) -> str:
    if index is None:
        return f"[{section}] {key}"
    return f"[{section}] {key}[{index}] ({OPENARM_V10_NAMES[index]})"


def _check(bad, section: str, key: str, value, allowed: Range) -> None:
    values = value if isinstance(value, list) else [value]
    for i, v in enumerate(values):
        if not allowed.allows(v):
            where = _key(section, key, i if isinstance(value, list) else None)
            bad(where, f"{v:g} is outside the allowed range {allowed}")


def check_ranges(cfg, bad) -> None:
    """Call `bad(key, why)` (which raises) on the first value outside its allowed range."""
    for (section, key), allowed in RANGES.items():
        node = cfg
        for part in section.split("."):
            node = getattr(node, part)
        _check(bad, section, key, getattr(node, key), allowed)
    # Staleness against the haptics stream: a limit shorter than two of its periods would
    # call every command stale.
    min_staleness_ms = 2000.0 / cfg.haptics.rate_hz
    if cfg.safety.staleness_ms < min_staleness_ms:
        bad("[safety] staleness_ms", f"{cfg.safety.staleness_ms:g} is outside the allowed range "
            f"[{min_staleness_ms:g}, 100] ms (two periods of [haptics] rate_hz = {cfg.haptics.rate_hz:g} Hz)")
    if cfg.haptics.lowpass_cutoff_hz >= cfg.haptics.rate_hz / 2:
        bad("[haptics] lowpass_cutoff_hz", f"{cfg.haptics.lowpass_cutoff_hz:g} is outside the allowed range "
            f"(0, {cfg.haptics.rate_hz / 2:g}) Hz (below half of [haptics] rate_hz)")
    status_period_ms = 1000.0 / cfg.rig.status_rate_hz
    if cfg.safety.status_timeout_ms < 2 * status_period_ms:
        bad("[safety] status_timeout_ms", f"{cfg.safety.status_timeout_ms:g} is outside the allowed range "
            f"[{2 * status_period_ms:g}, 1000] ms (two periods of [rig] status_rate_hz = {cfg.rig.status_rate_hz:g} Hz)")
    for role in ("leader", "follower"):
        arm = getattr(cfg, role)
        for key, allowed in ARM_RANGES.items():
            _check(bad, role, key, getattr(arm, key), allowed)
        for (sub, key), allowed in ARM_SUBSECTION_RANGES.items():
            _check(bad, f"{role}.{sub}", key, getattr(getattr(arm, sub), key), allowed)
        v = arm.min_loop_hz
        if v != 0 and not (math.isfinite(v) and MIN_LOOP_HZ <= v <= MIN_LOOP_SHARE * arm.loop_hz):
            bad(f"[{role}] min_loop_hz", f"{v:g} is outside the allowed range 0 (automatic) or "
                f"[{MIN_LOOP_HZ:g}, {MIN_LOOP_SHARE * arm.loop_hz:g}] Hz (at most {MIN_LOOP_SHARE:g} × "
                f"[{role}] loop_hz = {arm.loop_hz:g} Hz, or the rig goes SAFE on the loop's jitter)")
        if arm.publish_hz > arm.loop_hz:
            bad(f"[{role}] publish_hz", f"{arm.publish_hz:g} is outside the allowed range "
                f"(0, {arm.loop_hz:g}] Hz (at most [{role}] loop_hz)")
        for key in VELOCITY_KEYS:
            for i, (v, mtype) in enumerate(zip(getattr(arm, key), OPENARM_V10_TYPES)):
                v_max = motor_type(mtype).v_max
                if v > v_max:
                    bad(_key(role, key, i), f"{v:g} is outside the allowed range (0, {v_max:g}] rad/s "
                        f"(the {mtype}'s velocity range)")
    _check_clamp_order(cfg, bad)


def _check_clamp_order(cfg, bad) -> None:
    """feedback clamp ≤ wire clamp ≤ the leader motor's maximum torque, joint by joint."""
    feedback, wire = cfg.safety.torque_clamp_nm, cfg.safety.wire_clamp_nm
    for i, mtype in enumerate(OPENARM_V10_TYPES):
        t_max = motor_type(mtype).t_max
        if wire[i] > t_max:
            bad(_key("safety", "wire_clamp_nm", i),
                f"{wire[i]:g} is outside the allowed range [{feedback[i]:g}, {t_max:g}] N·m "
                f"(from [safety] torque_clamp_nm up to the {mtype}'s maximum torque)")
        if feedback[i] > wire[i]:
            bad(_key("safety", "torque_clamp_nm", i),
                f"{feedback[i]:g} is outside the allowed range [0, {wire[i]:g}] N·m "
                f"(at most [safety] wire_clamp_nm, which carries gravity compensation and feedback)")
