"""`bench pipeline`'s hop figures (hw_core/bench/pipeline.py, echo.py): the real-time link timed
between two processes of its own, and the rows made from the round trips."""

import pytest

from hw_core.bench.echo import HOP_MESSAGES
from hw_core.bench.pipeline import HOP_LINKS, REALTIME_LINK, _hop_rows, _measure_realtime_hops

pytestmark = pytest.mark.timeout(180)


def test_the_realtime_link_is_timed_between_a_ping_and_an_echo_process(tmp_path):
    trips, refused = _measure_realtime_hops(tmp_path, hops=10)
    for kind in HOP_MESSAGES:
        assert len(trips[(REALTIME_LINK, kind)]) >= 5 and min(trips[(REALTIME_LINK, kind)]) > 0
        assert len(trips[("udp_realtime", kind)]) >= 5
    assert refused == "" or "not permitted" in refused   # as the machine allows


def test_the_rows_halve_round_trips_and_compare_each_link_with_udp_of_its_own_run():
    trips = {}
    for kind in HOP_MESSAGES:
        trips[("udp", kind)] = [100.0] * 10
        trips[("udp_realtime", kind)] = [50.0] * 10
        trips[(REALTIME_LINK, kind)] = [300.0] * 10
        for link in HOP_LINKS:
            trips[(link, kind)] = [800.0] * 10
    rows = {name: value for name, value, _ in _hop_rows(trips, "tcp")}
    assert rows["hop_tcp_joint_state_p50_us"] == 400.0 and rows["hop_tcp_joint_state_over_udp"] == 8.0
    assert rows[f"hop_{REALTIME_LINK}_image_p50_us"] == 150.0
    assert rows[f"hop_{REALTIME_LINK}_image_over_udp"] == 6.0      # against the real-time pair's own UDP
    assert rows["zenoh_hop_p50_us"] == 400.0                         # the task's link, as before
