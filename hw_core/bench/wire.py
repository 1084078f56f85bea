"""A leader's wire, read back from its emulated bus's candump log ([leader] wire_log): per MIT
command frame the motor, the time of its cycle (its joint1 frame: the frames of one cycle go out
one after the other, each answered, so a later joint's frame time jitters by the ones before
it), the torque and gains it carried, and the feedback part
beyond gravity compensation, with g taken at the positions the motors reported in the cycle
before (the ones the leader computed this cycle's torques with: it sends joint1 … gripper in
order, each frame answered at once). Used by the fault table and by the tests that judge the wire."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hw_core.can.emulator_server import read_wire_log
from hw_core.can.motor import openarm_v10_motors
from hw_core.can.protocol import MitCommand, SpecialCommand, decode_feedback, decode_mit_command

SPECIAL_PREFIX = b"\xff" * 7   # enable / disable / zero / clear: FF×7, then the command byte


class LeaderWire:
    def __init__(self, path: Path, gravity):
        motors = openarm_v10_motors()
        by_send = {m.send_id: (i, m) for i, m in enumerate(motors)}
        by_recv = {m.recv_id: (i, m) for i, m in enumerate(motors)}
        q, known = np.zeros(8), np.zeros(8, dtype=bool)
        g = np.zeros(8)
        cycle_t = 0.0
        self.commands: list[tuple[float, int, MitCommand, float | None]] = []
        self.disabled_at: dict[int, float] = {}   # joint index → first disable frame (wall s)
        for t, frame in read_wire_log(path):
            special = frame.data[:7] == SPECIAL_PREFIX
            if frame.arbitration_id in by_recv and not special:
                i, m = by_recv[frame.arbitration_id]
                q[i], known[i] = decode_feedback(frame, m.motor_type).p, True
            elif frame.arbitration_id in by_send and special:
                if frame.data[7] == SpecialCommand.DISABLE:
                    self.disabled_at.setdefault(by_send[frame.arbitration_id][0], t)
            elif frame.arbitration_id in by_send:
                i, m = by_send[frame.arbitration_id]
                if i == 0:  # a new cycle, computed with the positions of the last one
                    cycle_t = t
                    if known.all():
                        g = gravity(q.copy())
                cmd = decode_mit_command(frame, m.motor_type)
                self.commands.append((cycle_t, i, cmd, cmd.t - g[i] if known.all() else None))
        self.motor_types = [m.motor_type for m in motors]

    def joint(self, i: int) -> list[tuple[float, MitCommand, float | None]]:
        return [(t, cmd, fb) for t, j, cmd, fb in self.commands if j == i]

    def feedback_gone_at(self, after_s: float, until_s: float, below_nm: float = 0.05) -> float | None:
        """The first time after `after_s` from which every MIT frame up to `until_s` carries
        less than `below_nm` of feedback (on every joint), or None if it never settles there."""
        gone = None
        for t, _, _, fb in self.commands:
            if t <= after_s or t > until_s or fb is None:
                continue
            if abs(fb) >= below_nm:
                gone = None
            elif gone is None:
                gone = t
        return gone

    def feedback_before(self, at_s: float, span_s: float) -> float:
        """The largest feedback (N·m, any joint) on the wire in the `span_s` before `at_s`."""
        return max((float(abs(fb)) for t, _, _, fb in self.commands if at_s - span_s <= t < at_s and fb is not None),
                   default=0.0)

    def last_frame_at(self) -> float | None:
        return self.commands[-1][0] if self.commands else None
