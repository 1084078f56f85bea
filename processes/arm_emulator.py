"""arm_emulator process: an emulated arm (Damiao motors on the Pinocchio plant, the leader's
operator hand or the follower's wall) answering on a `udp_loopback` CAN bus.

Started by an arm process whose arm is `device = "emulated"`, `emulator = "process"`
(hw_core/arm/device.py `emulator_process`), never by the supervisor: it belongs to that arm
and lives as long as its bus is open. It prints one line, `emulator ready on port N`, once
its bus is open, logs to stderr (the arm's log), and stops on SIGTERM, or when the arm process
dies (PR_SET_PDEATHSIG). Where its arm's loop runs real-time (`realtime_priority`), so does
the emulator: it stands in for motors that answer in hardware, and at normal priority the
loop would wait for a Python process behind the machine's other work.

    python -m processes.arm_emulator --config ARM.json --role leader --parent-pid PID [--run-dir D]
"""

import argparse
import sys

from hw_core.arm.device import EMULATOR_READY, die_with_parent, emulated_arm, wire_log_for
from hw_core.can.bus import UDP_LOOPBACK, BusConfig, BusOpenError
from hw_core.can.emulator_server import run_emulated_arm
from hw_core.config import ConfigError, load_task
from hw_core.runtime import freeze_heap, request_realtime, setup_logging


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m processes.arm_emulator")
    parser.add_argument("--config", required=True, help="a config holding the arm's section and [robot]")
    parser.add_argument("--role", choices=["leader", "follower"], required=True)
    parser.add_argument("--parent-pid", type=int, required=True, help="the arm process: this one dies with it")
    parser.add_argument("--run-dir", default=".", help="where the arm's wire_log goes")
    args = parser.parse_args(argv)
    die_with_parent(args.parent_pid)
    setup_logging(f"{args.role}-emulator")
    try:
        cfg = load_task(args.config)
    except ConfigError as exc:
        print(f"{args.role}-emulator: {exc}", file=sys.stderr)
        return 2
    arm = getattr(cfg, args.role)
    emulator = emulated_arm(args.role, arm, cfg.robot.mount)

    def ready(port) -> None:
        print(f"{EMULATOR_READY}{port.bus.port}", flush=True)
        sys.stdout.close()  # nothing else goes there: nobody reads it after this line

    refused = request_realtime(arm.realtime_priority)
    if refused:
        print(f"{args.role}-emulator: realtime_priority: {refused}", file=sys.stderr)
    freeze_heap()  # the motors answer within the loop's cycle, never behind a full collection
    bus = BusConfig(interface=UDP_LOOPBACK, channel="0", fd=arm.fd, options={"serve": True})
    try:
        run_emulated_arm(bus, emulator, on_ready=ready, wire_log=wire_log_for(args.role, arm, args.run_dir))
    except BusOpenError as exc:
        print(f"{args.role}-emulator: {exc}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
