"""`hapticworld bench …`: benchmarks that print figures (a table, or one JSON object)."""

from __future__ import annotations

import sys

from hw_core.bench.report import print_report


def cmd_pipeline(args) -> int:
    from hw_core.bench.pipeline import run_pipeline_bench

    print_report("pipeline", run_pipeline_bench(args.duration, args.task), args.json)
    return 0


def cmd_haptics(args) -> int:
    from hw_core.bench.haptics import run_haptics_bench

    print_report("haptics", run_haptics_bench(args.duration, realtime_priority=args.realtime_priority), args.json)
    return 0


def cmd_robot(args) -> int:
    from hw_core.robot.bench import bench_gravity

    figures = bench_gravity(args.n)
    print_report("robot", [(k, v, "µs" if k.endswith("_us") else "") for k, v in figures.items()], args.json)
    return 0


def cmd_latency(args) -> int:
    from hw_core.bench.latency import run_latency_bench

    print_report("latency", run_latency_bench(args.duration, remote=not args.local_only), args.json)
    return 0


def cmd_model(args) -> int:
    from hw_core.bench.model import bench_model

    from hw_core.model.device import DeviceError

    try:
        rows = bench_model(tiny_steps=args.steps, include_iws=not args.tiny_only, device=args.device, bf16=args.bf16)
    except DeviceError as exc:
        print(f"error: --device: {exc}", file=sys.stderr)
        return 2
    print_report("model", rows, args.json)
    return 0


def cmd_sim(args) -> int:
    from hw_core.sim.bench import bench_sim

    print_report("sim", bench_sim(args.task, episodes=args.episodes), args.json)
    return 0


def cmd_faults(args) -> int:
    import sys

    from hw_core.bench.faults import print_fault_table, run_fault_table

    rows = run_fault_table(args.only, progress=lambda line: print(line, file=sys.stderr, flush=True))
    print_fault_table(rows, args.json)
    return 0


def cmd_filters(args) -> int:
    from hw_core.config import HapticsConfig
    from hw_core.haptics.filters import KalmanTorqueFilter, LowPassFilter
    from hw_core.haptics.tuning import plot_step_responses, step_figures, step_response

    h = HapticsConfig()
    filters = {"kalman (defaults)": KalmanTorqueFilter(h.kalman_process_var, h.kalman_measurement_var, 0.15),
               "kalman (before 2026-12-17: 50 / 0.2)": KalmanTorqueFilter(50.0, 0.2, 0.15),
               f"low-pass {h.lowpass_cutoff_hz:g} Hz": LowPassFilter(h.lowpass_cutoff_hz)}
    rows = []
    for name, torque_filter in filters.items():
        figures = step_figures(*step_response(torque_filter, 0.1, h.rate_hz))
        rows += [(f"{name} {key}", value, "") for key, value in figures.items()]
    if args.plot:
        plot_step_responses(filters, args.plot, rate_hz=h.rate_hz)
        rows.append(("plot", str(args.plot), ""))
    print_report("filters", rows, args.json)
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: timing figures measured on this machine")
    bench = p.add_subparsers(dest="bench", required=True, metavar="BENCH")
    pipe = bench.add_parser("pipeline", help="tick jitter, deadline misses, zenoh vs UDP hop, logger throughput")
    pipe.add_argument("--duration", type=float, default=10.0, metavar="S")
    pipe.add_argument("--task", default="demo_replay")
    pipe.add_argument("--json", action="store_true", help="print one JSON object")
    pipe.set_defaults(func=cmd_pipeline)
    hap = bench.add_parser("haptics", help="CAN loop rate/jitter, prediction→wire latency, smoothness per filter")
    hap.add_argument("--duration", type=float, default=10.0, metavar="S", help="per filter")
    hap.add_argument("--realtime-priority", type=int, default=0, metavar="P",
                     help="run the leader's and haptics' loops SCHED_FIFO at P ([leader]/[haptics] "
                          "realtime_priority; default 0: normal scheduling, as the demo)")
    hap.add_argument("--json", action="store_true", help="print one JSON object")
    hap.set_defaults(func=cmd_haptics)
    def cmd_can_loop(args) -> int:
        from hw_core.bench.can_loop import run_can_loop_bench

        print_report("can-loop", run_can_loop_bench(args.duration, args.rate_hz, beside=args.beside,
                                                    realtime_priority=args.realtime_priority), args.json)
        return 0
    can = bench.add_parser("can-loop", help="the leader's CAN loop at 1 kHz: sleep baseline, emulator in process / in "
                                            "another process; where each cycle's time goes")
    can.add_argument("--duration", type=float, default=10.0, metavar="S", help="per loop")
    can.add_argument("--rate-hz", type=float, default=1000.0, help="target loop rate (default 1000)")
    can.add_argument("--beside", metavar="TASK", help="while that task's rig (less its leader) runs, e.g. demo")
    can.add_argument("--realtime-priority", type=int, default=0, metavar="P",
                     help="run the loops SCHED_FIFO at P (1-98), as [leader] realtime_priority does")
    can.add_argument("--json", action="store_true", help="print one JSON object")
    can.set_defaults(func=cmd_can_loop)
    rob = bench.add_parser("robot", help="Pinocchio g(q), forward dynamics and plant step costs")
    rob.add_argument("-n", type=int, default=2000)
    rob.add_argument("--json", action="store_true", help="print one JSON object")
    rob.set_defaults(func=cmd_robot)
    sim = bench.add_parser("sim", help="MuJoCo steps/s, rendered frames/s, time for 100 play episodes")
    sim.add_argument("--task", default="wipe", choices=["wipe", "box_pivot", "kettlebell", "microwave"])
    sim.add_argument("--episodes", type=int, default=3, help="episodes actually generated (then extrapolated to 100)")
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.set_defaults(func=cmd_sim)
    mod = bench.add_parser("model", help="world-model step latency (tiny, iws), parameters, training samples/s")
    mod.add_argument("--steps", type=int, default=100, help="timed tiny steps")
    mod.add_argument("--tiny-only", action="store_true", help="skip the iws config")
    mod.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:N or auto")
    mod.add_argument("--bf16", action="store_true", help="bf16 autocast")
    mod.add_argument("--json", action="store_true", help="print one JSON object")
    mod.set_defaults(func=cmd_model)
    fil = bench.add_parser("filters", help="each haptic filter's response to a step of the 10 Hz targets")
    fil.add_argument("--plot", metavar="PNG", help="also draw the step responses")
    fil.add_argument("--json", action="store_true", help="print one JSON object")
    fil.set_defaults(func=cmd_filters)
    flt = bench.add_parser("faults", help="each fault against the emulated rig: time to safe on the wire, loss, recovery")
    flt.add_argument("--only", action="append", metavar="FAULT", help='one fault by name, e.g. "SIGKILL haptics" (repeatable)')
    flt.add_argument("--json", action="store_true", help="print one JSON object")
    flt.set_defaults(func=cmd_faults)
    lat = bench.add_parser("latency", help="leader command → torque on the wire, inference local and remote (netns)")
    lat.add_argument("--duration", type=float, default=15.0, metavar="S")
    lat.add_argument("--local-only", action="store_true", help="skip the two-host run (needs root for ip netns)")
    lat.add_argument("--json", action="store_true", help="print one JSON object")
    lat.set_defaults(func=cmd_latency)
