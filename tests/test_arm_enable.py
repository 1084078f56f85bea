"""When an arm may enable its motors: the rig up, the loop steady, no fault left latched."""

from hw_core.arm.enable import EnableGate

PERIOD = 0.002


def steady_cycles(gate, start, seconds):
    t = start
    while t < start + seconds:
        gate.on_cycle(t, t)
        t += PERIOD
    return t


def test_enables_only_with_permission_and_a_loop_holding_its_rate():
    gate = EnableGate(PERIOD, status_timeout_s=0.5, steady_s=0.5)
    t = steady_cycles(gate, 0.0, 1.0)
    assert "supervisor" in gate.waiting_for(t)                  # no status yet
    gate.on_status(False, "", t)
    assert "rig" in gate.waiting_for(t)                         # the others are still loading
    gate.on_status(True, "", t)
    assert gate.waiting_for(t) == ""
    gate.on_cycle(t, t + 0.011)                                 # a cycle 11 ms late: not steady
    assert "rate" in gate.waiting_for(t + 0.011)
    t = steady_cycles(gate, t + 0.011, 0.51)
    gate.on_status(True, "", t)
    assert gate.waiting_for(t) == ""
    assert "supervisor" in gate.waiting_for(t + 0.6)            # its status went stale


def test_after_a_fault_waits_for_the_latch_and_the_operator():
    gate = EnableGate(PERIOD, status_timeout_s=0.5, steady_s=0.0)
    gate.on_status(True, "", 0.0)
    gate.on_cycle(0.0, 0.0)
    gate.on_fault("joint3 (DM4340, id 0x03): over-temperature (0xB)")
    gate.on_status(True, "", 0.01)                              # the supervisor has not seen it yet
    assert "waiting for the supervisor to latch it" in gate.waiting_for(0.01)
    gate.on_status(False, "leader: joint3 (DM4340, id 0x03): over-temperature (0xB)", 0.02)
    for t in (0.03, 5.0, 100.0):                                # however long it waits
        gate.on_status(False, "leader: joint3 …", t)
        assert "fault clear" in gate.waiting_for(t)
    gate.on_status(True, "", 100.1)                             # the operator cleared it
    assert gate.waiting_for(100.1) == ""
