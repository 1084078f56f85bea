"""`hapticworld bench …`: benchmarks that print figures (a table, or one JSON object)."""

from __future__ import annotations

from hw_core.bench.report import print_report


def cmd_pipeline(args) -> int:
    from hw_core.bench.pipeline import run_pipeline_bench

    print_report("pipeline", run_pipeline_bench(args.duration, args.task), args.json)
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: timing figures measured on this machine")
    bench = p.add_subparsers(dest="bench", required=True, metavar="BENCH")
    pipe = bench.add_parser("pipeline", help="tick jitter, deadline misses, zenoh vs UDP hop, logger throughput")
    pipe.add_argument("--duration", type=float, default=10.0, metavar="S")
    pipe.add_argument("--task", default="demo")
    pipe.add_argument("--json", action="store_true", help="print one JSON object")
    pipe.set_defaults(func=cmd_pipeline)
