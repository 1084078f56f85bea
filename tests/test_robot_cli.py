"""`hapticworld robot gravity|info`: output and error messages."""

import argparse
import json

import pytest

from tools import robot_cli

HOME = ["0", "0.2", "0", "1.2", "0", "0", "0", "-0.5"]


def run_cli(argv):
    parser = argparse.ArgumentParser(prog="hapticworld")
    robot_cli.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_gravity_table(capsys):
    assert run_cli(["robot", "gravity", *HOME]) == 0
    out = capsys.readouterr().out
    assert "mount 'body'" in out and "N*m" in out
    rows = [line.split() for line in out.splitlines() if line.startswith(("joint", "gripper"))][1:]
    assert [r[0] for r in rows] == ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6",
                                    "joint7", "gripper"]
    assert float(rows[3][2]) == pytest.approx(3.854, abs=1e-3)  # joint4 holds the forearm


def test_gravity_json_matches_the_model(capsys):
    from hw_core.robot.model import RobotModel

    assert run_cli(["robot", "gravity", *HOME, "--json", "--mount", "table"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["mount"] == "table" and result["unit"] == "N*m"
    expected = RobotModel.load("table").gravity([float(x) for x in HOME])
    assert list(result["gravity_nm"].values()) == pytest.approx(list(expected))
    assert list(result["q_rad"]) == list(result["gravity_nm"]) and len(result["q_rad"]) == 8


@pytest.mark.parametrize("values, message", [
    (["1", "2"], "expected 8 joint positions in rad"),
    ([], "got 0"),
    (HOME + ["0"], "got 9"),
    (["0", "0", "0", "abc", "0", "0", "0", "0"], "joint4: 'abc' is not a number"),
    (["0", "0", "0", "-1", "0", "0", "0", "0"], "joint4: -1 rad is outside its range [0, 2.44346]"),
    (["0", "0", "0", "0", "0", "0", "0", "inf"], "gripper: 'inf' is not a finite number"),
])
def test_gravity_argument_errors_name_what_to_fix(capsys, values, message):
    assert run_cli(["robot", "gravity", *values]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and captured.out == ""


def test_unknown_mount_is_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        run_cli(["robot", "gravity", *HOME, "--mount", "moon"])
    assert exc.value.code == 2
    assert "choose from" in capsys.readouterr().err


def test_info(capsys):
    assert run_cli(["robot", "info"]) == 0
    out = capsys.readouterr().out
    for word in ("joint1", "gripper", "DM8009", "DM4340", "DM4310", "3.4907", "moving mass 4.747 kg"):
        assert word in out
    assert run_cli(["robot", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [j["name"] for j in info["joints"]][-1] == "gripper"
    assert info["joints"][3]["effort_nm"] == 27.0


def test_hapticworld_command_has_robot(capsys):
    from tools.cli import main

    assert main(["robot", "gravity", *["0"] * 8, "--json"]) == 0
    assert abs(json.loads(capsys.readouterr().out)["gravity_nm"]["joint1"]) < 0.12
