import pytest

from hw_core.config import ConfigError, load_task
from hw_core.paths import TASKS


def write(tmp_path, text):
    path = tmp_path / "t.toml"
    path.write_text(text)
    return str(path)


def test_every_shipped_task_loads():
    tasks = sorted(TASKS.glob("*.toml"))
    assert tasks, "configs/tasks/ must ship at least the demo"
    for path in tasks:
        cfg = load_task(str(path))
        assert len(cfg.safety.torque_clamp_nm) == 8


def test_demo_by_name():
    cfg = load_task("demo")
    assert cfg.task.name == "demo" and cfg.rig.rate_hz == 10.0
    assert cfg.transport.hub.startswith("tcp/127.0.0.1:")
    assert cfg.transport.multicast_scouting is False


def test_missing_task_names_the_file_and_lists_tasks():
    with pytest.raises(ConfigError, match=r"nope\.toml: no such task config .*demo"):
        load_task("nope")


@pytest.mark.parametrize("text, message", [
    ("[safety]\ntorque_clamp_nm = [1, 2, 3]\n", r"\[safety\] torque_clamp_nm: expected 8 numbers, got 3"),
    ("[safety]\ntorque_clamp_nm = [1, 2, 3, 4, 5, 6, 7, -1]\n", r"\[safety\] torque_clamp_nm: every clamp"),
    ("[rig]\nrate_hz = \"fast\"\n", r"\[rig\] rate_hz: expected a number"),
    ("[rig]\nprocesses = [\"camera\", \"teleporter\"]\n", r"\[rig\] processes: unknown process 'teleporter'"),
    ("[camera]\nwidht = 3\n", r"\[camera\] widht: unknown key"),
    ("[inference.replay]\nloop = 1\n", r"\[inference.replay\] loop: expected true or false"),
    ("[bogus]\nx = 1\n", r"bogus: unknown key"),
    ("[rig\n", r"not valid TOML"),
    ("[feedback]\nenabled = \"yes\"\n", r"\[feedback\] enabled: expected true or false"),
    ("[inference.learned]\nthreads = -1\n", r"\[inference.learned\] threads: must be 0"),
    ("[leader.hand]\npress_repeat_s = 1.0\n", r"\[leader.hand\] press_repeat_s: must be 0 \(once\) or ≥ one press"),
    ("[leader.hand]\nstiffness = [1, 2, 3]\n", r"\[leader.hand\] stiffness: expected 8 numbers"),
    ("[leader.hand]\ndamping = [0, 0, 0, 0, 0, 0, 0, -1]\n", r"\[leader.hand\] damping: must not be negative"),
])
def test_bad_configs_name_the_file_and_key(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=message) as info:
        load_task(path)
    assert str(info.value).startswith(path)


def test_overrides_apply_and_are_validated(tmp_path):
    cfg = load_task("demo", {"transport.hub": "tcp/127.0.0.1:7999", "rig.rate_hz": 20})
    assert cfg.transport.hub == "tcp/127.0.0.1:7999" and cfg.rig.rate_hz == 20.0
    with pytest.raises(ConfigError, match="rate_hz"):
        load_task("demo", {"rig.rate_hz": 0})


def test_resolved_json_round_trips(tmp_path):
    from hw_core.config import save_resolved

    cfg = load_task("demo")
    path = tmp_path / "config.json"
    save_resolved(cfg, path)
    again = load_task(str(path))
    again.source_path = cfg.source_path
    assert again == cfg


# ----------------------------------------------------------------------------- unsafe values
@pytest.mark.parametrize("text, key, allowed", [
    ("[haptics]\nrate_limit_nm_per_s = -5\n", "[haptics] rate_limit_nm_per_s", "(0, 200] N·m/s"),
    ("[haptics]\nrate_limit_nm_per_s = 0\n", "[haptics] rate_limit_nm_per_s", "(0, 200] N·m/s"),
    ("[haptics]\nfade_s = 0\n", "[haptics] fade_s", "[0.02, 0.5] s"),
    ("[haptics]\nfade_s = 30\n", "[haptics] fade_s", "[0.02, 0.5] s"),
    ("[haptics]\nrate_hz = 5\n", "[haptics] rate_hz", "[100, 1000] Hz"),
    ("[haptics]\ngain = [1, 1, 1, -1, 1, 1, 1, 1]\n", "[haptics] gain[3] (joint4)", "[0, 2]"),
    ("[haptics]\ngain = [1, 1, 1, 1, 1, 1, 1, 9]\n", "[haptics] gain[7] (gripper)", "[0, 2]"),
    ("[haptics]\nlowpass_cutoff_hz = 150\n", "[haptics] lowpass_cutoff_hz", "(0, 100) Hz"),
    ("[haptics]\nkalman_process_var = 0\n", "[haptics] kalman_process_var", "(0, 1e+06]"),
    ("[safety]\nstatus_timeout_ms = -1\n", "[safety] status_timeout_ms", "(0, 1000] ms"),
    ("[safety]\nstatus_timeout_ms = 50\n", "[safety] status_timeout_ms", "[200, 1000] ms"),
    ("[safety]\nheartbeat_timeout_ms = -1\n", "[safety] heartbeat_timeout_ms", "[200, 2000] ms"),
    ("[safety]\nheartbeat_timeout_ms = 60000\n", "[safety] heartbeat_timeout_ms", "[200, 2000] ms"),
    ("[safety]\nstaleness_ms = 5000\n", "[safety] staleness_ms", "(0, 100] ms"),
    ("[safety]\nstaleness_ms = 0\n", "[safety] staleness_ms", "(0, 100] ms"),
    ("[safety]\nstaleness_ms = 5\n", "[safety] staleness_ms", "[10, 100] ms"),
    ("[safety]\nstaleness_ms = nan\n", "[safety] staleness_ms", "(0, 100] ms"),
    ("[safety]\ndegraded_after_misses = 1000\n", "[safety] degraded_after_misses", "[1, 10]"),
    ("[safety]\nrecover_after_ok = 0\n", "[safety] recover_after_ok", "[1, 100]"),
    ("[safety]\nsafe_after_degraded_s = -1\n", "[safety] safe_after_degraded_s", "(0, 5] s"),
    ("[rig]\nstatus_rate_hz = 0.5\n", "[rig] status_rate_hz", "[2, 200] Hz"),
    ("[rig]\nrealtime_priority = 99\n", "[rig] realtime_priority", "[0, 98]"),
    ("[leader]\nrealtime_priority = -1\n", "[leader] realtime_priority", "[0, 98]"),
    ("[haptics]\nrealtime_priority = 99\n", "[haptics] realtime_priority", "[0, 98]"),
    ("[logger]\nflush_interval_s = 5\n", "[logger] flush_interval_s", "(0, 1] s"),
    ("[transport]\nlease_ms = 0\n", "[transport] lease_ms", "[500, 10000] ms"),
    ("[leader]\nvelocity_limit_rad_s = [6, 6, 6, 6, 6, 6, 6, -1]\n",
     "[leader] velocity_limit_rad_s[7] (gripper)", "(0, inf] rad/s"),
    ("[leader]\nvelocity_limit_rad_s = [6, 6, 20, 6, 6, 6, 6, 6]\n",
     "[leader] velocity_limit_rad_s[2] (joint3)", "(0, 10] rad/s (the DM4340's velocity range)"),
    ("[follower]\nmax_speed_rad_s = [3, 3, 3, 3, 3, 3, 3, 0]\n",
     "[follower] max_speed_rad_s[7] (gripper)", "(0, inf] rad/s"),
    ("[follower]\nkp = [240, 240, 240, 240, 24, 31, 25, -16]\n", "[follower] kp[7] (gripper)", "[0, 500] N·m/rad"),
    ("[follower]\nkd = [3, 3, 3, 30, 0.2, 0.2, 0.2, 0.2]\n", "[follower] kd[3] (joint4)", "[0, 5] N·m·s/rad"),
    ("[follower]\ncommand_timeout_ms = -1\n", "[follower] command_timeout_ms", "[10, 1000] ms"),
    ("[leader]\nmotor_command_timeout_ms = 0\n", "[leader] motor_command_timeout_ms", "[10, 1000] ms"),
    ("[leader]\nloop_hz = 50\n", "[leader] loop_hz", "[100, 2000] Hz"),
    ("[leader]\nmotor_late_limit = 0\n", "[leader] motor_late_limit", "[1, 100] of the last 100 commands"),
    ("[leader]\nmin_loop_hz = 20\n", "[leader] min_loop_hz", "0 (automatic) or [50, 450] Hz"),
    ("[leader]\nmin_loop_hz = -1\n", "[leader] min_loop_hz", "0 (automatic) or [50, 450] Hz"),
    ("[follower]\nmin_loop_hz = 480\n", "[follower] min_loop_hz", "0 (automatic) or [50, 450] Hz (at most 0.9 × [follower] loop_hz"),
    ("[leader]\nloop_hz = 100\nmin_loop_hz = 95\n", "[leader] min_loop_hz", "0 (automatic) or [50, 90] Hz"),
    ("[leader.fault]\nstall_ms = 0\n", "[leader.fault] stall_ms", "(0, 100] ms"),
    ("[leader]\npublish_hz = 0\n", "[leader] publish_hz", "(0, 2000] Hz"),
    ("[leader]\npublish_hz = 800\n", "[leader] publish_hz", "(0, 500] Hz"),
    ("[leader]\nramp_s = -1\n", "[leader] ramp_s", "[0, 5] s"),
    ("[follower.wall]\nstiffness_nm_per_rad = -1\n", "[follower.wall] stiffness_nm_per_rad", "[0, 100000]"),
    ("[inference.virtual_wall]\nstiffness_nm_per_rad = -20\n",
     "[inference.virtual_wall] stiffness_nm_per_rad", "[0, 500] N·m/rad"),
    # The clamps' order: feedback clamp ≤ wire clamp ≤ the motor type's maximum torque.
    ("[safety]\ntorque_clamp_nm = [6, 6, 9, 4, 1.5, 1.5, 1.5, 1]\n",
     "[safety] torque_clamp_nm[2] (joint3)", "[0, 8] N·m (at most [safety] wire_clamp_nm"),
    ("[safety]\nwire_clamp_nm = [15, 60, 8, 8, 3, 3, 3, 2]\n",
     "[safety] wire_clamp_nm[1] (joint2)", "[6, 54] N·m (from [safety] torque_clamp_nm up to the DM8009's maximum torque)"),
    ("[safety]\nwire_clamp_nm = [15, 15, 8, 8, 3, 3, 3, 12]\n",
     "[safety] wire_clamp_nm[7] (gripper)", "[1, 10] N·m (from [safety] torque_clamp_nm up to the DM4310's"),
])
def test_unsafe_values_name_the_file_the_key_and_the_allowed_range(tmp_path, text, key, allowed):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_task(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {key}: ")
    assert "outside the allowed range " + allowed in message


def test_shipped_defaults_are_inside_every_range():
    from hw_core.config import TaskConfig

    TaskConfig().validate("defaults")


def test_the_heartbeat_bound_is_two_heartbeat_periods():
    from hw_core.config_ranges import MIN_HEARTBEAT_TIMEOUT_MS
    from hw_core.runtime import HEARTBEAT_PERIOD_S

    assert MIN_HEARTBEAT_TIMEOUT_MS == pytest.approx(2 * HEARTBEAT_PERIOD_S * 1000)


def test_a_run_with_an_unsafe_value_stops_with_one_line(tmp_path, capsys):
    from tools.run_cli import cmd_run

    class Args:
        task = write(tmp_path, "[haptics]\nrate_limit_nm_per_s = -5\n")
        set, out, duration = None, str(tmp_path / "run"), 1.0

    assert cmd_run(Args) == 2
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed == [f"error: {Args.task}: [haptics] rate_limit_nm_per_s: -5 is outside the allowed "
                       f"range (0, 200] N·m/s"]
