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
