"""The deadline and mode policy of DESIGN.md, without processes."""

from hw_core.config import SafetyConfig
from hw_core.supervision import Supervision

PERIOD = 0.1


def make(**safety):
    sup = Supervision(SafetyConfig(**safety), required=["inference", "logger"], started_at=0.0,
                      period_s=PERIOD)
    return sup


def healthy(sup, now):
    sup.set_alive({"inference", "logger"})
    for name in ("inference", "logger"):
        sup.heartbeat(name, "ok", "", now)


def step(sup, k, arrives: bool, now=None):
    t = k * PERIOD if now is None else now
    healthy(sup, t)
    sup.tick_published(k, t)
    if arrives:
        sup.prediction_arrived(k, t + 0.03)
    sup.check_deadlines(t + PERIOD + 1e-6)
    return sup.mode(t + PERIOD + 1e-6)


def test_starting_until_first_prediction():
    sup = make()
    healthy(sup, 0.0)
    assert sup.mode(0.0)[0] == "STARTING"
    assert step(sup, 0, arrives=False)[0] == "STARTING"
    assert sup.deadline_misses == 0  # start-up is not a miss
    assert step(sup, 1, arrives=True)[0] == "RUN"


def test_one_miss_holds_then_repeated_misses_degrade_and_recover():
    sup = make(degraded_after_misses=2, recover_after_ok=3)
    for k in range(3):
        assert step(sup, k, True)[0] == "RUN"
    mode, reason = step(sup, 3, False)
    assert mode == "RUN" and "holding" in reason       # hold the last target once
    assert step(sup, 4, False)[0] == "DEGRADED"
    assert step(sup, 5, False)[0] == "DEGRADED"
    assert sup.deadline_misses == 3 and sup.consecutive_misses == 3
    assert step(sup, 6, True)[0] == "DEGRADED"
    assert step(sup, 7, True)[0] == "DEGRADED"
    assert step(sup, 8, True)[0] == "RUN"               # 3 on time in a row


def test_late_prediction_is_a_miss():
    sup = make()
    step(sup, 0, True)
    healthy(sup, 0.1)
    sup.tick_published(1, 0.1)
    sup.prediction_arrived(1, 0.1 + PERIOD + 0.01)      # after its deadline
    sup.check_deadlines(0.1 + PERIOD + 0.02)
    assert sup.deadline_misses == 1
    assert abs(sup.late_ms - 110.0) < 1e-6 and sup.late_step == 1   # the reason says how late


def test_dead_or_hung_process_is_safe_until_back():
    sup = make(heartbeat_timeout_ms=500, startup_grace_s=1.0)
    for k in range(3):
        step(sup, k, True)
    sup.set_alive({"logger"})                           # inference lost its liveliness
    mode, reason = sup.mode(0.35)
    assert mode == "SAFE" and "inference: not running" in reason
    sup.set_alive({"inference", "logger"})
    sup.heartbeat("logger", "ok", "", 1.0)              # inference alive but silent: hung
    mode, reason = sup.mode(1.0)
    assert mode == "SAFE" and "inference: heartbeat late" in reason
    assert step(sup, 11, True)[0] == "RUN"


def test_process_reporting_an_error_is_safe():
    sup = make(startup_grace_s=0.0)
    step(sup, 0, True)
    healthy(sup, 0.2)
    sup.heartbeat("logger", "error", "disk full", 0.2)
    mode, reason = sup.mode(0.2)
    assert mode == "SAFE" and "logger: disk full" in reason


def test_estop_latches_over_everything():
    sup = make()
    step(sup, 0, True)
    sup.estop = True
    assert step(sup, 1, True)[0] == "ESTOP"
    sup.estop = False
    assert step(sup, 2, True)[0] == "RUN"


def test_no_prediction_after_grace_is_safe():
    sup = make(startup_grace_s=2.0)
    healthy(sup, 3.0)
    assert sup.mode(3.0) == ("SAFE", "no prediction has arrived")


def test_latency_percentiles():
    sup = make()
    for k in range(100):
        healthy(sup, k * PERIOD)
        sup.tick_published(k, k * PERIOD)
        sup.prediction_arrived(k, k * PERIOD + (0.010 if k < 98 else 0.050))
    assert abs(sup.latency_p50_ms - 10.0) < 1e-6
    assert sup.latency_p99_ms >= 10.0


def test_misses_going_on_in_degraded_reach_safe_and_recover_by_themselves():
    sup = make(degraded_after_misses=2, recover_after_ok=3, safe_after_degraded_s=1.0)
    for k in range(3):
        assert step(sup, k, True)[0] == "RUN"
    modes = [step(sup, k, False)[0] for k in range(3, 20)]     # 1.7 s of misses
    assert modes[1] == "DEGRADED"
    first_safe = modes.index("SAFE")
    # DEGRADED began at the second miss; SAFE comes 1 s (10 steps) later and stays.
    assert first_safe == 1 + 10 and set(modes[first_safe:]) == {"SAFE"}
    assert "deadline misses for" in sup.mode(2.0)[1]
    assert [step(sup, k, True)[0] for k in range(20, 23)] == ["SAFE", "SAFE", "RUN"]


def test_a_motor_fault_latches_safe_until_the_operator_clears_it():
    sup = Supervision(SafetyConfig(), required=["leader", "logger"], started_at=0.0,
                      period_s=PERIOD, expects_predictions=False)
    sup.set_alive({"leader", "logger"})
    for name in ("leader", "logger"):
        sup.heartbeat(name, "ok", "", 1.0)
    assert sup.mode(1.0)[0] == "RUN" and sup.arms_enable(1.0)
    sup.heartbeat("leader", "fault", "joint3 (DM4340, id 0x03): over-temperature (0xB)", 2.0)
    mode, reason = sup.mode(2.0)
    assert mode == "SAFE" and "joint3 (DM4340, id 0x03): over-temperature (0xB)" in reason
    assert "hapticworld fault clear" in reason
    assert not sup.arms_enable(2.0)
    # The arm, its motors disabled, reports in again as healthy: the fault stays latched,
    # however long it waits, and nothing may enable the arm.
    for t in (2.1, 5.0, 60.0):
        sup.heartbeat("leader", "warn", "motors disabled: fault latched", t)
        sup.heartbeat("logger", "ok", "", t)
        assert sup.mode(t)[0] == "SAFE" and not sup.arms_enable(t)
    assert "over-temperature" in sup.clear_fault()
    assert sup.mode(60.0)[0] == "RUN" and sup.arms_enable(60.0)
    # A new fault report latches again.
    sup.heartbeat("leader", "fault", "joint1 (DM8009, id 0x01): no reply", 61.0)
    assert sup.mode(61.0)[0] == "SAFE" and "joint1" in sup.fault


def test_arms_may_not_enable_until_every_process_is_up():
    sup = Supervision(SafetyConfig(), required=["leader", "inference"], started_at=0.0,
                      period_s=PERIOD)
    sup.set_alive({"leader", "inference"})
    sup.heartbeat("leader", "ok", "waiting for the rig", 0.5)
    assert not sup.arms_enable(0.5)                  # inference has not sent a heartbeat yet
    sup.heartbeat("inference", "ok", "", 0.6)
    assert sup.arms_enable(0.6)


def test_the_next_deadline_is_the_earliest_unsettled_one():
    sup = make()
    assert sup.next_deadline() == float("inf")          # nothing pending: no wake needed
    sup.tick_published(0, 1.0)
    sup.tick_published(1, 1.1)
    assert sup.next_deadline() == 1.0 + PERIOD
    sup.check_deadlines(1.0 + PERIOD)                    # step 0 settled (a start-up miss)
    assert sup.next_deadline() == 1.1 + PERIOD


def test_a_wakeup_ends_the_sleep_before_its_due_time_and_none_is_lost():
    import threading

    from hw_core.clock import mono_s
    from hw_core.runtime import Wakeup

    wakeup = Wakeup()
    woke = threading.Event()

    def sleeper():
        wakeup.sleep_until(mono_s() + 60.0)   # a minute, unless woken
        woke.set()

    thread = threading.Thread(target=sleeper, daemon=True)
    thread.start()
    while not woke.is_set():                  # bounded: the test's own timeout
        wakeup.set()                          # a message arrives (set before or during the sleep)
        woke.wait(0.01)
    thread.join(5)
    assert not thread.is_alive()
    wakeup.set()                              # arrived while the inputs were being read:
    started = mono_s()
    wakeup.sleep_until(mono_s() + 60.0)       # the next sleep returns at once
    assert mono_s() - started < 30.0
    wakeup.sleep_until(mono_s() + 0.01)       # cleared: a plain due time is slept to


def test_a_refused_realtime_request_says_how_to_allow_it_or_not_ask(monkeypatch):
    import os

    from hw_core.runtime import request_realtime

    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    message = request_realtime(20)
    assert "not permitted" in message and "cap_sys_nice" in message and "[rig] realtime_priority = 0" in message
    assert request_realtime(0) == ""          # not asked for: nothing tried, nothing said


REALTIME_PROBE = """
import json, os, subprocess, sys, time
from hw_core.ports import free_port
from hw_core.runtime import process_threads, request_realtime
from hw_core.transport import Transport, TransportConfig
port = free_port()
cfg = TransportConfig(rig=f"rt{port}", hub=f"tcp/127.0.0.1:{port}")
hub = Transport(cfg, "rt_probe", is_hub=True)
refused = request_realtime(7)
# A peer in another process joins after the request: zenoh starts the link's threads then.
peer = subprocess.Popen([sys.executable, "-c", "import sys, time; from hw_core.transport import Transport, "
                         "TransportConfig; t = Transport(TransportConfig(rig=sys.argv[1], hub=sys.argv[2]), 'peer'); "
                         "time.sleep(30)", cfg.rig, cfg.hub])
deadline = time.monotonic() + 20
while time.monotonic() < deadline and not any(n.startswith("rx-") for n in process_threads().values()):
    time.sleep(0.05)
time.sleep(0.5)
threads = {name + "/" + str(tid): os.sched_getscheduler(tid) & 0xFF == os.SCHED_FIFO
           for tid, name in process_threads().items()}
peer.kill()
print(json.dumps({"refused": refused, "threads": threads}))
hub.close()
"""


def test_a_realtime_process_runs_its_transports_threads_at_its_priority():
    import json
    import os
    import subprocess
    import sys

    import pytest

    from tests.rig import REPO

    out = subprocess.run([sys.executable, "-c", REALTIME_PROBE], cwd=REPO, capture_output=True, text=True,
                         timeout=90)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if result["refused"]:
        pytest.skip(f"this machine refuses SCHED_FIFO: {result['refused']}")
    threads = result["threads"]
    zenoh = {name: fifo for name, fifo in threads.items() if not name.startswith("python")}
    # Every zenoh thread runs real-time, those of the link made after the request too ...
    assert any(name.startswith("rx-") for name in zenoh) and all(zenoh.values()), threads
    # ... and the process's other threads (numpy's BLAS workers) keep their normal priority.
    others = {name: fifo for name, fifo in threads.items() if name.startswith("python")}
    assert sum(others.values()) == 1, threads   # the calling thread only


def test_only_zenohs_threads_are_taken_for_the_transports(monkeypatch):
    import threading

    import hw_core.runtime as runtime

    own = threading.get_native_id()
    listed = {own: "python", own + 1: "app-0", own + 2: "rx-3", own + 3: "python", own + 4: "tx-0",
              own + 5: "cv-worker", own + 6: "net-1", own + 7: "acc-0"}
    monkeypatch.setattr(runtime, "process_threads", lambda: listed)
    assert runtime.transport_threads() == [own + 1, own + 2, own + 4, own + 6, own + 7]
    # A thread a zenoh callback started carries that thread's name: left alone when it calls.
    listed[own] = "rx-3"
    assert own + 2 not in runtime.transport_threads()
    # Without the calling thread's own name nothing is raised.
    del listed[own]
    assert runtime.transport_threads() == []


def test_the_reason_tells_late_predictions_from_none_at_all():
    sup = make(degraded_after_misses=2, safe_after_degraded_s=1.0)
    for k in range(3):
        step(sup, k, True)
    for k in range(3, 6):                                # nothing comes
        mode, reason = step(sup, k, False)
    assert mode == "DEGRADED" and reason.endswith("no prediction has arrived since step 3"), reason
    # Step 4's prediction turns up 250 ms after its tick, long after its deadline.
    sup.prediction_arrived(4, 4 * PERIOD + 0.25)
    mode, reason = step(sup, 6, False)
    assert "the latest prediction came 250 ms after its tick (step 4)" in reason, reason
    for k in range(7, 20):
        mode, reason = step(sup, k, False)
    assert mode == "SAFE" and reason.startswith("deadline misses for"), reason
    assert "(step 4)" in reason
    # A new run of misses after recovery starts its own account.
    for k in range(20, 25):
        step(sup, k, True)
    for k in range(25, 28):
        mode, reason = step(sup, k, False)
    assert reason.endswith("no prediction has arrived since step 25"), reason


def test_recovering_in_degraded_says_so_and_stragglers_do_not_rewrite_the_account():
    sup = make(degraded_after_misses=2, recover_after_ok=3, safe_after_degraded_s=5.0)
    for k in range(3):
        step(sup, k, True)
    for k in range(3, 6):
        step(sup, k, False)
    mode, reason = step(sup, 6, True)                       # one on time: still DEGRADED, recovering
    assert mode == "DEGRADED" and reason == "recovering: 1 of 3 on-time predictions in a row", reason
    for k in range(7, 9):
        step(sup, k, True)
    assert sup.mode(0.9)[0] == "RUN"
    for k in range(9, 12):                                  # a new run of misses …
        mode, reason = step(sup, k, False)
    sup.prediction_arrived(10, 10 * PERIOD + 0.15)          # … whose own step 10 came 150 ms late
    sup.prediction_arrived(4, 4 * PERIOD + 0.9)             # and a straggler of the first run
    mode, reason = step(sup, 12, False)
    assert "the latest prediction came 150 ms after its tick (step 10)" in reason, reason
    assert sup.latency_p99_ms >= 150.0                      # the late ones count in the percentiles


def test_a_loop_starts_with_its_setup_beyond_the_collectors_reach():
    import gc

    from hw_core.runtime import freeze_heap

    made_in_setup = [object() for _ in range(10)]
    before = gc.get_freeze_count()
    try:
        freeze_heap()
        assert gc.get_freeze_count() >= before + len(made_in_setup)
    finally:
        gc.unfreeze()  # the test process's own heap back as it was
