"""`hapticworld bench can-loop`: the leader's CAN loop at its target rate, one emulated arm.

Three loops in one run, each for `duration_s` at `rate_hz` (default 1 kHz):
- `sleep`: a bare loop on the same schedule (hw_core/runtime.py LoopTimer: time.sleep to the
  next due time), doing nothing: the baseline, what this machine's sleep alone gives;
- `in_process`: the leader's enabled loop with the emulated arm in its own process (`[leader]
  emulator = "in_process"`, the default): the loop also computes the motors and the plant;
- `process`: the same loop with the arm emulated in another process over the `udp_loopback`
  CAN bus (`emulator = "process"`): what the loop costs on a real adapter.

The loop is processes/arm_can.py's enabled leader cycle, call for call, in this process: loop
timer, enable gate, the two subscriptions' `latest()`, the control law, the bus exchange, health,
state readout, leader/state published at `publish_hz` and the heartbeat at 10 Hz on a zenoh session of its own (a private
hub on a free port). The supervisor's status and haptics' torque command are
handed to the control law directly each cycle (as if both were fresh: the law takes its full
path), so no other process is needed; their decoding (10 and 200 messages a second) is not
counted.

Per loop: rate (1 / median cycle interval, and cycles / duration), jitter (|interval − median|,
p50 / p99) and overruns; per emulated loop, where the cycle's time goes (mean µs per cycle):
inputs, control law, bus encode, bus send, bus receive/wait (in-process: the emulated motors
and plant run inside send), bus decode and checks, health and state readout, publish (state and heartbeat). What is
left of the period is the sleep. A motor fault (a loop starved past the motors' command
timeout, as on a real arm) ends that loop early: its figures are then over `measured_s`, and
`fault` says what happened.

`--beside TASK` runs the three loops while that task's rig runs beside them (its own hub and
ports, its leader left out: the bench's loop stands for it), e.g. `--beside demo`: the learned
model stepping at 10 Hz, haptics, the logger and the operator view.
"""

from __future__ import annotations

import time
from contextlib import contextmanager, nullcontext

import numpy as np

from hw_core.supervision import percentile

PHASES = ("inputs", "control", "bus_encode", "bus_send", "bus_receive", "bus_decode", "state", "publish")


class TimedPort:
    """Wraps a MotorBus's frame port and accounts the time of each send and receive call, and
    when the first send of a cycle began (what came before it in the exchange is encoding)."""

    def __init__(self, port):
        self.port = port
        self.send_s = self.recv_s = 0.0
        self.first_send_at: float | None = None
        self.recv_before_send_s = 0.0

    def __getattr__(self, name):  # last_fd, bus, … of the wrapped port
        return getattr(self.port, name)

    def send(self, frame, timeout=None, fd=None):
        t = time.perf_counter()
        if self.first_send_at is None:
            self.first_send_at = t
            self.recv_before_send_s = self.recv_s
        try:
            self.port.send(frame, timeout, fd)
        finally:
            self.send_s += time.perf_counter() - t

    def recv(self, timeout_s):
        t = time.perf_counter()
        try:
            return self.port.recv(timeout_s)
        finally:
            self.recv_s += time.perf_counter() - t

    def shutdown(self):
        self.port.shutdown()

    def start_cycle(self):
        self.send_s = self.recv_s = self.recv_before_send_s = 0.0
        self.first_send_at = None


def interval_figures(stamps_s: list[float], duration_s: float) -> dict:
    """Rate and jitter of a loop from the times its cycles started."""
    intervals = np.diff(np.asarray(stamps_s))
    if not len(intervals):
        return {"loop_hz": 0.0, "achieved_hz": 0.0, "jitter_p50_ms": 0.0, "jitter_p99_ms": 0.0}
    median = float(np.median(intervals))
    deviation_ms = list(np.abs(intervals - median) * 1000)
    return {"loop_hz": 1.0 / median, "achieved_hz": len(intervals) / duration_s,
            "jitter_p50_ms": percentile(deviation_ms, 50), "jitter_p99_ms": percentile(deviation_ms, 99)}


def sleep_loop(rate_hz: float, duration_s: float) -> dict:
    """The baseline: the loop timer alone."""
    from hw_core.runtime import LoopTimer, freeze_heap

    freeze_heap()  # as every loop starts
    timer, stamps = LoopTimer(rate_hz), []
    end = time.monotonic() + duration_s
    while True:
        cycle = timer.wait()
        if cycle.now >= end:
            break
        stamps.append(cycle.now)
    return {**interval_figures(stamps, duration_s), "overruns": timer.overruns}


def leader_loop(emulator: str, rate_hz: float, duration_s: float, publish_hz: float = 100.0,
                realtime_priority: int = 0) -> dict:
    """The enabled leader loop against an emulated arm (`emulator`: in_process or process; a
    process emulator runs at the arm's `realtime_priority`, as arm_can's does)."""
    from hw_core import topics
    from hw_core.arm.device import min_loop_hz, open_arm
    from hw_core.arm.enable import EnableGate, worst_health
    from hw_core.arm.leader import LeaderControl, LeaderLimits
    from hw_core.can.motor import MotorFault
    from hw_core.clock import mono_s, stamp_ns
    from hw_core.config import load_task
    from hw_core.ports import free_port
    from hw_core.robot.model import RobotModel
    from hw_core.runtime import LoopTimer, freeze_heap
    from hw_core.transport import Transport
    from schemas import Heartbeat, JointState

    port = free_port()
    cfg = load_task("demo", {"transport.hub": f"tcp/127.0.0.1:{port}", "transport.rig": f"benchcan{port}",
                             "leader.loop_hz": rate_hz, "leader.publish_hz": min(publish_hz, rate_hz),
                             "leader.emulator": emulator, "leader.realtime_priority": realtime_priority})
    arm, s = cfg.leader, cfg.safety
    model = RobotModel.load(cfg.robot.mount)
    transport = Transport(cfg.transport, "bench-can-loop", is_hub=True)
    try:
        state_pub = transport.publisher(topics.LEADER_STATE)
        heartbeat_pub = transport.publisher(topics.heartbeat("leader"))
        status_sub = transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=False)
        torque_sub = transport.subscriber(topics.LEADER_TORQUE_CMD)
        with open_arm("leader", arm, cfg.robot.mount) as device:
            motors = device.motors
            timed = TimedPort(motors._port)  # the bench's own tap on the bus's frame port
            motors._port = timed
            motors.enable()
            control = LeaderControl(model.gravity, LeaderLimits(
                feedback_clamp_nm=np.array(s.torque_clamp_nm), wire_clamp_nm=np.array(s.wire_clamp_nm),
                staleness_s=s.staleness_ms / 1000, status_timeout_s=s.status_timeout_ms / 1000,
                velocity_limit=np.array(arm.velocity_limit_rad_s), lower=model.limits.lower,
                upper=model.limits.upper, ramp_s=arm.ramp_s, fade_s=cfg.haptics.fade_s,
                rate_limit_nm_per_s=cfg.haptics.rate_limit_nm_per_s))
            gate = EnableGate(1.0 / rate_hz, s.status_timeout_ms / 1000, min_rate_hz=min_loop_hz(arm))
            publish_every = max(1, round(arm.loop_hz / arm.publish_hz))
            feedback = np.zeros(8)
            feedback[3] = 0.5                      # a small push on joint4, well inside the clamps
            q, dq, tau = motors.state_arrays()
            wire = np.zeros(8)
            control.start(mono_s())
            gate.on_enabled(mono_s())
            freeze_heap()  # as ProcessRuntime.loop does before arm_can's first cycle
            timer = LoopTimer(rate_hz)
            spent = dict.fromkeys(PHASES, 0.0)
            stamps, last_beat, fault = [], 0.0, ""
            start = mono_s()
            end = start + duration_s
            while True:
                cycle = timer.wait()
                if cycle.now >= end:
                    break
                stamps.append(cycle.now)
                t0 = time.perf_counter()
                now, now_wall_ns = mono_s(), stamp_ns()
                gate.on_cycle(cycle.t, cycle.now)
                status_sub.latest()
                torque_sub.latest()
                control.on_status("RUN", True, now)
                control.on_torque_command(feedback, stamp_ns(), True, now, cycle.index)
                t1 = time.perf_counter()
                wire, _ = control.compute(now, stamp_ns(), q, dq)
                t2 = time.perf_counter()
                timed.start_cycle()
                try:
                    motors.send_torques(wire)
                except MotorFault as exc:  # e.g. this process starved for longer than the motors' timeout
                    fault, end = str(exc), mono_s()
                    break
                t3 = time.perf_counter()
                worst_health(gate.loop_health(now), ("ok", ""), ("ok", control.reason))
                q, dq, tau = motors.state_arrays()
                t4 = time.perf_counter()
                if now - last_beat >= 0.1:         # ProcessRuntime.heartbeat
                    last_beat = now
                    heartbeat_pub.put(Heartbeat(process="leader", pid=0, state="ok", message="",
                                                loop_hz=timer.rate_hz, overruns=timer.overruns,
                                                dropped_messages=0, uptime_s=now))
                if cycle.index % publish_every == 0:
                    state_pub.put(JointState(role="leader", q=q, dq=dq, tau=tau, tau_cmd=wire,
                                             motor_state=[m.state for m in motors.motors], enabled=True,
                                             feedback_step=control.cmd_step), stamp=now_wall_ns)
                t5 = time.perf_counter()
                encode = (timed.first_send_at or t3) - t2 - timed.recv_before_send_s
                spent["inputs"] += t1 - t0
                spent["control"] += t2 - t1
                spent["bus_encode"] += encode
                spent["bus_send"] += timed.send_s
                spent["bus_receive"] += timed.recv_s
                spent["bus_decode"] += (t3 - t2) - encode - timed.send_s - timed.recv_s
                spent["state"] += t4 - t3
                spent["publish"] += t5 - t4
            late = sum(m.late_feedbacks for m in motors.motors)
            missed = sum(m.missed_feedbacks for m in motors.motors)
    finally:
        transport.close()
    cycles = max(1, len(stamps))
    figures = {**interval_figures(stamps, end - start), "overruns": timer.overruns,
               "late_feedbacks": late, "missed_feedbacks": missed, "measured_s": end - start}
    if fault:
        figures["fault"] = fault
    figures.update({f"{phase}_us": 1e6 * spent[phase] / cycles for phase in PHASES})
    figures["busy_us"] = sum(figures[f"{phase}_us"] for phase in PHASES)
    return figures


UNITS = {"loop_hz": "Hz (1 / median cycle interval)", "achieved_hz": "Hz (cycles / duration)",
         "jitter_p50_ms": "ms (|interval − median|)", "jitter_p99_ms": "ms", "overruns": "cycles a period late",
         "late_feedbacks": "motor answers after the 5 ms deadline", "missed_feedbacks": "unanswered commands",
         "busy_us": "µs per cycle, all phases (the rest of the period is sleep)",
         "measured_s": "s measured (less than --duration only when a motor fault ended the loop)",
         "fault": "(what ended it: the motors' 300 ms command timeout is hit by a starved loop)"}


@contextmanager
def rig_beside(task: str, start_timeout_s: float = 120.0):
    """The task's rig, its leader left out (the bench's loop stands for it), running on a hub
    and ports of its own until the block ends: what the loop shares the machine with."""
    import tempfile
    from pathlib import Path

    from hw_core import topics
    from hw_core.bench.rig import start_rig, stop_rig
    from hw_core.config import load_task
    from hw_core.ports import free_port
    from hw_core.transport import Transport

    port = free_port()
    processes = [name for name in load_task(task).rig.processes if name != "leader"]
    cfg = load_task(task, {"transport.hub": f"tcp/127.0.0.1:{port}", "transport.rig": f"benchbeside{port}",
                           "viewer.port": free_port(), "rig.processes": processes})
    with tempfile.TemporaryDirectory() as tmp:
        rig = start_rig(cfg, Path(tmp) / "run")
        transport = Transport(cfg.transport, "bench-beside")
        try:
            statuses = transport.subscriber(topics.SUPERVISOR_STATUS)
            deadline = time.monotonic() + start_timeout_s
            while time.monotonic() < deadline:
                status = statuses.latest()
                if status is not None and status.mode == "RUN":
                    break
                time.sleep(0.1)
            else:
                raise RuntimeError(f"the {task} rig did not reach RUN within {start_timeout_s:g} s")
            yield ", ".join(cfg.rig.processes)
        finally:
            transport.close()
            stop_rig(rig)


def run_can_loop_bench(duration_s: float = 10.0, rate_hz: float = 1000.0,
                       loops: tuple[str, ...] = ("sleep", "in_process", "process"),
                       beside: str | None = None, realtime_priority: int = 0) -> list[tuple]:
    """The figures of each loop; with `beside`, while that task's rig (less its leader) runs;
    with `realtime_priority`, the loops run SCHED_FIFO (as `[leader] realtime_priority` runs
    arm_can's, the emulator process with it; the rig beside does not inherit it)."""
    from hw_core.runtime import request_realtime

    rows = [("target_hz", rate_hz, "Hz")]
    with rig_beside(beside) if beside else nullcontext("") as rig:
        if rig:
            rows.append(("beside", f"{beside}: {rig}", "(the task's rig, its leader left out)"))
        if realtime_priority:
            refused = request_realtime(realtime_priority)
            rows.append(("realtime", refused or f"SCHED_FIFO {realtime_priority}", "(the loops' scheduling)"))
        for name in loops:
            figures = (sleep_loop(rate_hz, duration_s) if name == "sleep" else
                       leader_loop(name, rate_hz, duration_s, realtime_priority=realtime_priority))
            for key, value in figures.items():
                unit = UNITS.get(key, "µs per cycle, mean" if key.endswith("_us") else "")
                rows.append((f"{name}_{key}", value, unit))
    return rows
