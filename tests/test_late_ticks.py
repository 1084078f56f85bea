"""The inference process's account of late Ticks, without processes."""

from hw_core.late_ticks import LateTicks
from schemas import Header, Tick

PERIOD_NS = 100_000_000


def tick(step, sent_ns):
    return Tick(step=step, deadline_ns=sent_ns + PERIOD_NS, period_ns=PERIOD_NS).with_header(
        Header(seq=step, source="test", stamp_ns=sent_ns))


def test_on_time_ticks_say_nothing_and_late_ones_are_reported_at_most_every_few_seconds():
    watch = LateTicks(report_every_s=5.0)
    t0 = 1_000_000_000_000
    assert all(watch.seen([tick(k, t0 + k * PERIOD_NS)], t0 + k * PERIOD_NS + 2_000_000) == ""
               for k in range(50))
    # Two stale Ticks drained at once, the newest 300 ms old.
    now = t0 + 60 * PERIOD_NS
    note = watch.seen([tick(55, now - 500_000_000), tick(56, now - 400_000_000),
                       tick(57, now - 300_000_000)], now)
    assert "1 seen > 50 ms after they were sent (worst 300 ms), 2 stale ones skipped, up to step 57" in note
    # Within the next 5 s it only counts …
    assert watch.seen([tick(58, now)], now + 200_000_000) == ""
    # … then says what it counted since.
    later = now + 6_000_000_000
    note = watch.seen([tick(90, later - 120_000_000)], later)
    assert "2 seen" in note and "worst 200 ms" in note and "0 stale" in note, note
