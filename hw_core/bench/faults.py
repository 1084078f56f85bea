"""`hapticworld bench faults`: each fault against the emulated rig, judged on the leader's wire.

The rig is the `virtual_wall` task (camera, leader, haptics, inference, logger under the
supervisor) with the emulated hand holding joint4 pressed into the wall, so that feedback is
felt when the fault comes. The leader's emulated bus logs every frame ([leader] wire_log); the
table reads it back (hw_core/bench/wire.py). For each fault:
- felt_nm: the largest feedback on the wire in the 0.1 s before the fault (what was to go);
- safe_ms: from the fault to the first frame from which no joint carries feedback (for the
  next 0.5 s, before a restarted process could be back); for the
  e-stop from the supervisor's ESTOP status (the order reaching it), for a motor fault from its
  first sign on the wire to every motor disabled, for the arm process itself (its loop is gone)
  the motors' own command timeout;
- lost_s: what the logger lost (logger faults: the span before the fault missing from its file);
- back: "by itself" with the seconds to RUN again, or what the operator had to do;
- loop_hz: the leader's CAN loop rate before and during a SIGSTOP (a stalled subscriber must
  not change it).
Targets (issue 15): feedback 0 within 50 ms of haptics dying, within 150 ms of inference
hanging, within 20 ms of the e-stop; the logger loses at most 1 s; nothing re-enables an arm by
itself after a motor fault.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hw_core import topics
from hw_core.bench.rig import start_rig
from hw_core.bench.wire import LeaderWire
from hw_core.config import load_task
from hw_core.ports import free_port
from hw_core.robot.model import RobotModel
from hw_core.transport import Transport
from schemas import OperatorCommand

WALL_Q4 = 1.35
JUDGED_S = 0.5   # the wire is judged this long after the fault: before any restart is back
PRESSING = {"leader.hand.press_hold_s": 600.0, "leader.hand.press_repeat_s": 0.0, "leader.wire_log": "leader_wire.log",
            "safety.startup_grace_s": 30.0}


@dataclass
class Fault:
    name: str
    act: str                      # "kill", "stop" (then SIGCONT), "estop", "drill", "garbage", "supervisor"
    process: str = ""             # for kill / stop
    overrides: dict = field(default_factory=dict)
    target: str = ""


FAULTS = [
    *[Fault(f"SIGKILL {p}", "kill", p, target="feedback 0 ≤ 50 ms" if p == "haptics" else "")
      for p in ("haptics", "inference", "logger", "camera", "leader")],
    *[Fault(f"SIGSTOP {p}", "stop", p, target="feedback 0 ≤ 150 ms" if p == "inference" else "")
      for p in ("haptics", "inference", "logger", "camera", "leader")],
    Fault("SIGKILL supervisor", "supervisor"),
    Fault("motor error code", "drill", overrides={"leader.fault.kind": "over_temperature", "leader.fault.after_s": 4.0},
          target="no re-enable by itself"),
    Fault("silent motor", "drill", overrides={"leader.fault.kind": "silence", "leader.fault.after_s": 4.0},
          target="no re-enable by itself"),
    Fault("late motor", "drill", overrides={"leader.fault.kind": "late", "leader.fault.after_s": 4.0},
          target="no re-enable by itself"),
    Fault("e-stop", "estop", target="feedback 0 ≤ 20 ms"),
    Fault("NaN / out-of-bound predictor", "garbage",
          overrides={"inference.virtual_wall.stiffness_nm_per_rad": 500.0, "inference.virtual_wall.position_rad": -1.0}),
]
PROCESS_MODULE = {"leader": "arm_can --role leader"}


class Watch:
    """The bench's peer on the rig: statuses, leader states and the leader's heartbeats."""

    def __init__(self, cfg):
        self.transport = Transport(cfg.transport, "bench-faults")
        self.status = self.transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=True)
        self.statuses, self.states, self.loop_hz = [], [], []
        self.transport.on_message(topics.LEADER_STATE, self.states.append)
        self.transport.on_message(topics.heartbeat("leader"),
                                  lambda hb: self.loop_hz.append((time.time(), hb.loop_hz)))
        self.publisher = self.transport.publisher(topics.OPERATOR_COMMAND)

    def poll(self):
        self.statuses += self.status.drain()
        return self.statuses[-1] if self.statuses else None

    def wait(self, predicate, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(0.01)
        return None

    def mode_is(self, *modes):
        return lambda: (s := self.poll()) is not None and s.mode in modes and s.header.source == "supervisor"

    def close(self):
        self.transport.close()


def _pressing(state, model: RobotModel) -> bool:
    """The hand has pushed joint4 into the wall and the leader renders the push-back."""
    feedback = np.abs(np.array(state.tau_cmd) - model.gravity(np.array(state.q))).max()
    return state.q[3] > WALL_Q4 + 0.02 and feedback > 0.5


def _pid(run_dir: Path, process: str) -> int | None:
    module = PROCESS_MODULE.get(process, process)
    out = subprocess.run(["pgrep", "-f", f"processes.{module} --config {run_dir}"],
                         capture_output=True, text=True).stdout.split()
    return int(out[0]) if out else None


def _rate_during(watch: Watch, since: float, until: float) -> float:
    rates = [hz for t, hz in watch.loop_hz if since < t < until]
    return float(np.median(rates)) if rates else 0.0


def _logger_lost_s(run_dir: Path, fault_s: float) -> float | None:
    from hw_core.data.episode_reader import read_episode

    before = []
    for path in sorted(run_dir.glob("*.mcap")):
        ep = read_episode(path)
        stamps = [t for t, _ in ep.messages("/leader/state")] if "/leader/state" in ep.topics() else []
        before += [t / 1e9 for t in stamps if t / 1e9 <= fault_s]
    return fault_s - max(before) if before else None


def run_fault(fault: Fault, model: RobotModel) -> dict:
    port = free_port()
    overrides = {"transport.hub": f"tcp/127.0.0.1:{port}", "transport.rig": f"faults{port}",
                 **PRESSING, **fault.overrides}
    cfg = load_task("virtual_wall", overrides)
    row = {"fault": fault.name, "felt_nm": None, "safe_ms": None, "lost_s": None, "back": "", "loop_hz": "",
           "target": fault.target}
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        rig = start_rig(cfg, run_dir)
        watch = Watch(cfg)
        try:
            if fault.act == "garbage":
                return _garbage(row, watch, run_dir)
            if not watch.wait(watch.mode_is("RUN"), 90):
                row["back"] = "rig never reached RUN"
                return row
            pressing = watch.wait(lambda: any(_pressing(s, model) for s in watch.states[-20:]), 60)
            if not pressing:
                row["back"] = "the hand never pressed into the wall"
                return row
            if fault.act == "drill":
                return _drill(row, watch, run_dir, model)
            pid = _pid(run_dir, fault.process) if fault.process else None
            fault_s = time.time()
            if fault.act == "kill":
                os.kill(pid, signal.SIGKILL)
            elif fault.act == "stop":
                os.kill(pid, signal.SIGSTOP)
            elif fault.act == "supervisor":
                rig.kill()
            elif fault.act == "estop":
                watch.publisher.put(OperatorCommand(action="estop"))
                estop = watch.wait(lambda: watch.poll() and next(
                    (s for s in watch.statuses if s.mode == "ESTOP"), None), 5)
                fault_s = estop.header.stamp_ns / 1e9 if estop else fault_s
            time.sleep(2.0)  # the window the wire is judged over
            if fault.act == "stop":
                row["loop_hz"] = (f"{_rate_during(watch, fault_s - 3, fault_s):.0f} → "
                                  f"{_rate_during(watch, fault_s + 0.5, fault_s + 2):.0f}")
                os.kill(pid, signal.SIGCONT)
            if fault.act == "supervisor":
                leader = _pid(run_dir, "leader")
                watch.wait(lambda: leader is None or not os.path.exists(f"/proc/{leader}"), 10)
                row["back"] = "rig gone (start it again)"
            elif fault.act == "estop":
                watch.publisher.put(OperatorCommand(action="release_estop"))
                row["back"] = _back(watch, "operator: release e-stop", fault_s)
            else:
                row["back"] = _back(watch, "by itself", fault_s)
            wire = LeaderWire(run_dir / "leader_wire.log", model.gravity)
            if fault.process == "leader":
                # Its loop is gone, and so are its emulated motors (they live in the process):
                # a real motor's own command timeout drops its torque.
                row["safe_ms"] = f"frames stop; real motors: their {cfg.leader.motor_command_timeout_ms:.0f} ms timeout"
            elif fault.act == "supervisor":
                # The leader fades its feedback over fade_s while holding gravity, then ramps
                # gravity out (which, judged against full gravity, would read as feedback).
                fade_s = cfg.haptics.fade_s
                gone = wire.feedback_gone_at(fault_s, fault_s + fade_s + 0.005)
                row["safe_ms"] = round((gone - fault_s) * 1000, 1) if gone else None
                row["felt_nm"] = round(wire.feedback_before(fault_s, 0.1), 2)
                if wire.disabled_at:
                    row["back"] += (f"; leader faded feedback, ramped gravity out, disabled all motors "
                                    f"{(max(wire.disabled_at.values()) - fault_s) * 1000:.0f} ms after")
            else:
                # Judged before anything comes back (a restart takes ≥ 0.5 s, a release 2 s).
                gone = wire.feedback_gone_at(fault_s, fault_s + JUDGED_S)
                row["safe_ms"] = round((gone - fault_s) * 1000, 1) if gone else None
                row["felt_nm"] = round(wire.feedback_before(fault_s, 0.1), 2)
            if fault.process == "logger":
                lost = _logger_lost_s(run_dir, fault_s)
                row["lost_s"] = round(lost, 3) if lost is not None else None
            return row
        finally:
            watch.close()
            if rig.poll() is None:
                rig.send_signal(signal.SIGINT)
                try:
                    rig.wait(30)
                except subprocess.TimeoutExpired:
                    rig.kill()


def _back(watch: Watch, how: str, since_s: float, since: str = "the fault") -> str:
    """How the rig came back to RUN, and how long after `since` (wall s)."""
    if watch.wait(watch.mode_is("RUN"), 30):
        return f"{how}, RUN {time.time() - since_s:.1f} s after {since}"
    status = watch.poll()
    if status is not None and status.fault:
        return f"fault latched ({status.fault[:70]}): waits for the operator"
    return f"not back within 30 s (mode {status.mode if status else '?'})"


def _drill(row: dict, watch: Watch, run_dir: Path, model: RobotModel) -> dict:
    safe = watch.wait(lambda: (s := watch.poll()) is not None and s.fault, 30)
    if not safe:
        row["back"] = "no fault latched"
        return row
    time.sleep(0.5)  # the disable frames are flushed to the wire log
    wire = LeaderWire(run_dir / "leader_wire.log", model.gravity)
    if wire.disabled_at:
        first_sign = _first_sign(run_dir, wire)
        row["safe_ms"] = (round((max(wire.disabled_at.values()) - first_sign) * 1000, 1) if first_sign
                          else "counted, not timed (late answers)")
    # Nothing re-enables the arm by itself: it stays SAFE with the fault latched, 9 s long.
    if watch.wait(watch.mode_is("RUN", "STARTING"), 9.0):
        row["back"] = "RE-ENABLED BY ITSELF"
        return row
    fault_text = watch.poll().fault
    watch.publisher.put(OperatorCommand(action="fault_clear"))
    row["back"] = _back(watch, f"latched ({fault_text[:60]}), stayed SAFE 9 s; operator: fault clear",
                        time.time(), "the clear")
    return row


def _first_sign(run_dir: Path, wire: LeaderWire) -> float | None:
    """When the fault first showed on the wire: an error code in a motor's answer, or the last
    answer of a motor that went silent (before the host gave up on it)."""
    from hw_core.can.emulator_server import read_wire_log
    from hw_core.can.motor import openarm_v10_motors

    recv = {m.recv_id for m in openarm_v10_motors()}
    last_answer = {}
    for t, frame in read_wire_log(run_dir / "leader_wire.log"):
        if frame.arbitration_id in recv and frame.data[:7] != b"\xff" * 7:
            code = frame.data[0] >> 4
            if code not in (0, 1):
                return t
            last_answer[frame.arbitration_id] = t
    disabled = min(wire.disabled_at.values())
    silent = [t for t in last_answer.values() if disabled - t > 0.05]
    return min(silent) if silent else None


def _garbage(row: dict, watch: Watch, run_dir: Path) -> dict:
    started = time.monotonic()
    safe = watch.wait(lambda: (s := watch.poll()) is not None and "predictor virtual_wall" in s.reason, 90)
    if not safe:
        row["back"] = "never refused"
        return row
    pid = _pid(run_dir, "inference")
    time.sleep(2.0)
    status = watch.poll()
    restarts = dict(zip(status.process_names, status.process_restarts)).get("inference", 0)
    same = pid is not None and _pid(run_dir, "inference") == pid
    row["back"] = (f"SAFE {time.monotonic() - started:.1f} s after start, reason names the joint; "
                   f"process {'stayed up' if same else 'RESTARTED'} (restarts {restarts}); "
                   f"back by itself once outputs are good")
    row["safe_ms"] = "no feedback ever rendered"
    return row


def run_fault_table(names: list[str] | None = None, progress=print) -> list[dict]:
    model = RobotModel.load("body")
    rows = []
    for fault in FAULTS:
        if names and fault.name not in names:
            continue
        progress(f"[{len(rows) + 1}/{len(names) if names else len(FAULTS)}] {fault.name} …")
        try:
            rows.append(run_fault(fault, model))
        except Exception as exc:  # noqa: BLE001 - one broken drill must not lose the others' rows
            rows.append({"fault": fault.name, "felt_nm": None, "safe_ms": None, "lost_s": None,
                         "back": f"bench error: {type(exc).__name__}: {exc}", "loop_hz": "", "target": fault.target})
        progress(f"    {rows[-1]}")
    return rows


def print_fault_table(rows: list[dict], as_json: bool) -> None:
    import json

    if as_json:
        print(json.dumps({"benchmark": "faults", "rows": rows}))
        return
    columns = ("fault", "felt_nm", "safe_ms", "lost_s", "loop_hz", "back", "target")
    shown = [[("—" if row[c] in (None, "") else str(row[c])) for c in columns] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in shown)) for i, c in enumerate(columns)]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths)))
    for r in shown:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)))
