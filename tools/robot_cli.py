"""`hapticworld robot ...`: the robot model from the command line.

    hapticworld robot gravity Q1 ... Q8 [--json] [--mount body|table]   g(q) per joint [N*m]
    hapticworld robot info [--json] [--mount body|table]               joints, limits, masses
"""

from __future__ import annotations

import json
import math
import sys

from hw_core.robot.description import JOINT_NAMES, MOUNT_NAMES, load_data

USAGE_ERROR = 2


def register(subparsers) -> None:
    robot = subparsers.add_parser("robot", help="the OpenArm v10 right-arm model (Pinocchio)")
    sub = robot.add_subparsers(dest="robot_command", required=True, metavar="ROBOT_COMMAND")

    gravity = sub.add_parser(
        "gravity",
        help="gravity torque g(q) per joint [N*m]",
        description="Gravity torque g(q) [N*m] that holds the arm still at q. Give 8 joint "
                    f"positions in rad, in the order {' '.join(JOINT_NAMES)} (gripper in motor "
                    "rad: 0 closed, -1.0472 open).",
    )
    gravity.add_argument("q", nargs="*", metavar="Q", help="joint position [rad], 8 of them")
    gravity.add_argument("--json", action="store_true", help="print one JSON object")
    gravity.add_argument("--mount", choices=MOUNT_NAMES, default="body",
                         help="where the arm is mounted (default: body = on the OpenArm body)")
    gravity.set_defaults(func=gravity_command)

    info = sub.add_parser("info", help="joints, limits, motors and masses")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.add_argument("--mount", choices=MOUNT_NAMES, default="body", help="mount (default: body)")
    info.set_defaults(func=info_command)


def _error(message: str) -> int:
    print(f"hapticworld robot: error: {message}", file=sys.stderr)
    return USAGE_ERROR


def parse_joint_positions(texts: list[str], lower, upper) -> list[float]:
    """8 numbers [rad] inside the joint limits, or ValueError saying which to fix."""
    if len(texts) != len(JOINT_NAMES):
        raise ValueError(
            f"expected {len(JOINT_NAMES)} joint positions in rad ({' '.join(JOINT_NAMES)}), "
            f"got {len(texts)}" + (f": {' '.join(texts)}" if texts else "")
        )
    q = []
    for name, text, lo, hi in zip(JOINT_NAMES, texts, lower, upper):
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{name}: {text!r} is not a number (give the position in rad)") from None
        if not math.isfinite(value):
            raise ValueError(f"{name}: {text!r} is not a finite number")
        if not lo <= value <= hi:
            raise ValueError(f"{name}: {value:g} rad is outside its range [{lo:g}, {hi:g}] rad")
        q.append(value)
    return q


def gravity_command(args) -> int:
    from hw_core.robot.model import RobotModel  # pinocchio loads only when needed

    model = RobotModel.load(args.mount)
    try:
        q = parse_joint_positions(args.q, model.limits.lower, model.limits.upper)
    except ValueError as exc:
        return _error(str(exc))
    g = model.gravity(q)
    if args.json:
        print(json.dumps({
            "mount": args.mount,
            "unit": "N*m",
            "q_rad": dict(zip(JOINT_NAMES, q)),
            "gravity_nm": dict(zip(JOINT_NAMES, (float(x) for x in g))),
        }))
        return 0
    print(f"gravity torque g(q), OpenArm v10 right arm, mount '{args.mount}' "
          "(gravity along -z of the root frame)")
    print(f"{'joint':<8} {'q [rad]':>10} {'g [N*m]':>10}")
    for name, qi, gi in zip(JOINT_NAMES, q, g):
        gi = round(float(gi), 4) + 0.0  # no '-0.0000'
        print(f"{name:<8} {qi:>10.4f} {gi:>10.4f}")
    return 0


def info_command(args) -> int:
    from hw_core.robot.model import RobotModel

    model = RobotModel.load(args.mount)
    data = load_data()
    motors = [data["joints"][n]["motor"] for n in JOINT_NAMES[:-1]] + [data["gripper"]["motor"]]
    lim = model.limits
    masses = model.link_masses()
    joints = [
        {"name": name, "motor": motor, "lower_rad": float(lo), "upper_rad": float(hi),
         "velocity_rad_s": float(v), "effort_nm": float(e), "moving_mass_kg": masses[name]}
        for name, motor, lo, hi, v, e in zip(JOINT_NAMES, motors, lim.lower, lim.upper,
                                            lim.velocity, lim.effort)
    ]
    link0_mass = data["links"]["link0"]["mass"]
    if args.json:
        print(json.dumps({"robot": data["name"], "mount": args.mount, "joints": joints,
                          "moving_mass_kg": model.moving_mass(), "link0_mass_kg": link0_mass}))
        return 0
    print(f"{data['name']} on mount '{args.mount}': {len(JOINT_NAMES)} joints "
          "(gripper = one revolute joint in motor rad: 0 closed, -1.0472 open)")
    print(f"{'joint':<8} {'motor':<7} {'lower':>9} {'upper':>9} {'vel max':>9} {'effort':>7} {'mass':>7}")
    print(f"{'':<8} {'':<7} {'[rad]':>9} {'[rad]':>9} {'[rad/s]':>9} {'[N*m]':>7} {'[kg]':>7}")
    for j in joints:
        print(f"{j['name']:<8} {j['motor']:<7} {j['lower_rad']:>9.4f} {j['upper_rad']:>9.4f} "
              f"{j['velocity_rad_s']:>9.3f} {j['effort_nm']:>7.1f} {j['moving_mass_kg']:>7.3f}")
    print(f"moving mass {model.moving_mass():.3f} kg (link0, fixed to the mount: {link0_mass:.3f} kg); "
          "'mass' = the body each joint moves, fixed links merged")
    return 0
