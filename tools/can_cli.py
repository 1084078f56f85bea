"""`hapticworld can ...`: emulate an OpenArm on a CAN bus, scan the motors on a bus.

    hapticworld can emulate --interface udp_multicast --channel 239.74.163.2 [--duration S]
    hapticworld can emulate --interface udp_loopback --channel 0     (prints the port; then
    hapticworld can scan --interface udp_loopback --channel PORT)
    hapticworld can scan --interface socketcan --channel can0 [--json]

`scan` moves nothing: it sends only refresh requests and register reads (no enable, no command).
"""

import argparse
import dataclasses
import json
import sys

from hw_core.can.bus import UDP_LOOPBACK, ArmConfig, BusConfig, BusOpenError, MotorBus, ScanResult
from hw_core.can.emulator import ArmEmulator, RigidJointsPlant
from hw_core.can.emulator_server import run_emulated_arm

EXIT_OK = 0
EXIT_MISSING = 1  # scan: some motor did not answer or disagrees with the configuration
EXIT_BUS_ERROR = 2  # the bus could not be opened


def register(subparsers) -> None:
    can_parser = subparsers.add_parser("can", help="CAN bus: emulate an OpenArm, scan the motors")
    sub = can_parser.add_subparsers(dest="can_command", required=True, metavar="CAN_COMMAND")

    emulate = sub.add_parser(
        "emulate",
        help="answer on a bus as an emulated OpenArm v10 (8 motors) until Ctrl-C or --duration",
        description="Run an emulated OpenArm v10 arm (8 Damiao motors in MIT mode on a simple "
        "rigid-joint plant) answering on the given bus. Do not point it at a bus with real motors.",
    )
    _add_bus_arguments(emulate, required=True)
    emulate.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    emulate.add_argument("--step-hz", type=float, default=1000.0, help="plant steps per second (default 1000)")
    emulate.set_defaults(func=run_emulate)

    scan = sub.add_parser(
        "scan",
        help="list the motors that answer (ids, types, state, temperatures); moves nothing",
        description="Ask each configured OpenArm v10 motor for its state and registers, without "
        "enabling or commanding anything. Exit code 0: all answered and agree with the "
        "configuration; 1: some did not answer or disagree; 2: the bus could not be opened.",
    )
    _add_bus_arguments(scan, required=False)
    scan.add_argument("--timeout", type=float, default=0.05, metavar="S", help="wait for each answer (default 0.05 s)")
    scan.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    scan.set_defaults(func=run_scan)


def _add_bus_arguments(parser: argparse.ArgumentParser, required: bool) -> None:
    parser.add_argument(
        "--interface",
        required=required,
        default=None if required else "socketcan",
        help="python-can interface: socketcan, pcan, slcan, kvaser, virtual, udp_multicast, ..., or "
             "udp_loopback (this machine only: `can emulate` serves on --channel PORT, 0 for any free "
             "port, which it prints; `can scan` talks to that port)",
    )
    parser.add_argument(
        "--channel",
        required=required,
        default=None if required else "can0",
        help="python-can channel (can0, PCAN_USBBUS1, /dev/ttyACM0, 0, a multicast group, ...)",
    )
    parser.add_argument("--bitrate", type=int, default=1_000_000, help="nominal bit rate (default 1000000)")
    parser.add_argument("--fd", action=argparse.BooleanOptionalAction, default=True,
                        help="CAN-FD frames with BRS, as OpenArm runs (the default); --no-fd: classic CAN")
    parser.add_argument("--data-bitrate", type=int, default=5_000_000, help="CAN-FD data bit rate (default 5000000)")


def _bus_config(args) -> BusConfig:
    return BusConfig(
        interface=args.interface,
        channel=args.channel,
        bitrate=args.bitrate,
        fd=args.fd,
        data_bitrate=args.data_bitrate,
    )


def run_emulate(args) -> int:
    config = _bus_config(args)
    if config.interface == UDP_LOOPBACK:  # the emulator's end answers whoever speaks to its port
        config = dataclasses.replace(config, options={"serve": True})
    emulator = ArmEmulator(RigidJointsPlant())

    def ready(port) -> None:
        channel = port.bus.port if config.interface == UDP_LOOPBACK else config.channel
        print(
            f"emulating OpenArm v10 (8 motors, ids 0x01..0x08 -> 0x11..0x18) on "
            f"{config.interface}:{channel}; Ctrl-C to stop",
            flush=True,
        )

    try:
        server = run_emulated_arm(config, emulator, duration_s=args.duration, step_hz=args.step_hz, on_ready=ready)
    except BusOpenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BUS_ERROR
    print(
        f"stopped after {emulator.time_s:.1f} s emulated: "
        f"{server.frames_received - emulator.ignored_frames} frames for its motors, "
        f"{server.replies_sent} replies sent",
        flush=True,
    )
    return EXIT_OK


def run_scan(args) -> int:
    config = _bus_config(args)
    try:
        with MotorBus(config, ArmConfig(reply_timeout_s=args.timeout)) as motors:
            results = motors.scan()
    except BusOpenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BUS_ERROR
    missing = [r.name for r in results if not r.answered]
    with_problems = [r.name for r in results if r.problems]
    if args.json:
        print(
            json.dumps(
                {
                    "interface": config.interface,
                    "channel": config.channel,
                    "configured": len(results),
                    "answered": len(results) - len(missing),
                    "missing": missing,
                    "with_problems": with_problems,
                    "motors": [r.to_dict() for r in results],
                }
            )
        )
    else:
        print(format_scan_table(results))
        print(f"{len(results) - len(missing)} of {len(results)} motors answered on {config.interface}:{config.channel}")
    return EXIT_OK if not missing and not with_problems else EXIT_MISSING


def format_scan_table(results: "list[ScanResult]") -> str:
    header = ("motor", "type", "send", "recv", "state", "T mos", "T rotor", "pos rad", "notes")
    rows = [header]
    for r in results:
        rows.append(
            (
                r.name,
                r.motor_type,
                f"0x{r.send_id:02X}",
                f"0x{r.recv_id:02X}",
                r.state_text,
                "" if r.t_mos is None else f"{r.t_mos} °C",
                "" if r.t_rotor is None else f"{r.t_rotor} °C",
                "" if r.position is None else f"{r.position:+.3f}",
                "; ".join(r.problems),
            )
        )
    widths = [max(len(row[k]) for row in rows) for k in range(len(header))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows)
