"""The operator view: its HTTP server on its own, then the page in a real headless browser
(Debian's chromium, driven by Selenium) against a rig of real processes: emulated leader,
haptics, replay inference, logger and the viewer."""

import http.client
import json
import os
import queue
import re
import shutil
import signal
import tempfile
from pathlib import Path

import pytest

from hw_core.data.episode_reader import read_episode
from hw_core.viewer import LiveChannels, ViewerServer
from hw_core.viewer.commands import COMMANDS, CommandError, parse_command
from schemas import EpisodeEvent, OperatorCommand
from tests.helpers import free_port, wait_for, write_replay_episode
from tests.rig import StatusWatch, child_pid, make_rig, start_rig, stop, stop_and_report

pytestmark = pytest.mark.timeout(240)

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
NO_BROWSER = ("Debian's chromium is not installed "
              "(apt-get install -y chromium chromium-driver) or selenium is missing (pip install -e '.[test]')")


# ----------------------------------------------------------------------------- the server alone
@pytest.fixture()
def server():
    live, outbox = LiveChannels(), queue.Queue()
    srv = ViewerServer("127.0.0.1", 0, live, outbox)
    srv.start()
    yield srv
    srv.close()


def post(port, body, content_type="application/json", headers=None, path="/api/command"):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    conn.request("POST", path, data, {"Content-Type": content_type, **(headers or {})})
    reply = conn.getresponse()
    return reply.status, json.loads(reply.read())


def test_every_command_becomes_its_message():
    for name in COMMANDS:
        msg = parse_command(json.dumps({"command": name}).encode())
        if isinstance(msg, EpisodeEvent):
            assert msg.kind == name
        else:
            assert isinstance(msg, OperatorCommand) and msg.action == name
    assert parse_command(b'{"command": "success", "note": "clean wipe"}').note == "clean wipe"


@pytest.mark.parametrize("body, why", [
    (b"not json", "not JSON"),
    (b"[1, 2]", "JSON object"),
    (b'{"command": "launch"}', "'launch' is not one of"),
    (b'{"command": 3}', "is not one of"),
    (b'{"command": "start", "speed": 1}', "unknown keys ['speed']"),
    (b'{"command": "estop", "note": "x"}', "takes no note"),
    (b'{"command": "start", "note": 5}', "note must be a string"),
    (json.dumps({"command": "start", "note": "x" * 2000}).encode(), "longer than 1024"),
])
def test_bad_commands_are_refused_with_the_reason(server, body, why):
    with pytest.raises(CommandError, match=re.escape(why)):
        parse_command(body)
    status, reply = post(server.port, body)
    assert status == 400 and why in reply["error"] and reply["ok"] is False
    assert server.outbox.empty()


def test_the_server_validates_requests(server):
    assert post(server.port, {"command": "start"}, content_type="text/plain")[0] == 400
    status, reply = post(server.port, b"x" * 5000)
    assert status == 400 and "at most" in reply["error"]
    assert post(server.port, {"command": "estop"}, path="/api/nothing")[0] == 404
    status, reply = post(server.port, {"command": "estop"}, headers={"Origin": "http://evil.example"})
    assert status == 403 and "cross-origin" in reply["error"]
    status, reply = post(server.port, {"command": "estop"}, headers={"Host": "evil.example"})
    assert status == 403
    assert server.outbox.empty()
    status, reply = post(server.port, {"command": "estop"})
    assert (status, reply) == (200, {"ok": True, "sent": "estop"})
    assert server.outbox.get_nowait().action == "estop"


TOKEN = "0123456789abcdef0123"


def test_a_non_loopback_bind_without_a_token_is_refused(tmp_path):
    from hw_core.config import ConfigError, load_task

    with pytest.raises(ValueError, match=r"'0.0.0.0'.*needs a token \(\[viewer\] token\)"):
        ViewerServer("0.0.0.0", 0, LiveChannels(), queue.Queue())
    path = tmp_path / "t.toml"
    path.write_text('[viewer]\nhost = "0.0.0.0"\n')
    with pytest.raises(ConfigError) as info:
        load_task(str(path))
    message = str(info.value)
    assert message.startswith(f"{path}: [viewer] host: '0.0.0.0' is not a loopback address")
    assert "set [viewer] token" in message and "\n" not in message
    path.write_text('[viewer]\nhost = "0.0.0.0"\ntoken = "short"\n')
    with pytest.raises(ConfigError, match=r"\[viewer\] token: 5 characters; at least 16"):
        load_task(str(path))
    path.write_text(f'[viewer]\nhost = "0.0.0.0"\ntoken = "{TOKEN}"\n')
    assert load_task(str(path)).viewer.token == TOKEN


def test_off_loopback_every_command_needs_the_token():
    srv = ViewerServer("0.0.0.0", 0, LiveChannels(), queue.Queue(), token=TOKEN)
    srv.start()
    try:
        assert srv.url.endswith(f":{srv.port}/#token={TOKEN}")
        for headers in ({}, {"Authorization": "Bearer wrong-token-wrong-token"}, {"Authorization": TOKEN},
                        {"Authorization": f"Basic {TOKEN}"}):
            for command in ("release_estop", "feedback_on", "start"):
                status, reply = post(srv.port, {"command": command}, headers=headers)
                assert status == 401 and "needs its token ([viewer] token)" in reply["error"], headers
        assert srv.outbox.empty()
        status, reply = post(srv.port, {"command": "release_estop"}, headers={"Authorization": f"Bearer {TOKEN}"})
        assert (status, reply) == (200, {"ok": True, "sent": "release_estop"})
        assert srv.outbox.get_nowait().action == "release_estop"
    finally:
        srv.close()


def test_the_page_sends_its_token_with_every_command():
    script = (Path(__file__).resolve().parents[1] / "hw_core/viewer/static/app.js").read_text()
    assert 'get("token")' in script and "Authorization = `Bearer ${token}`" in script
    assert "headers: commandHeaders()" in script


def test_a_new_stream_starts_with_every_channel(server):
    server.live.publish("status", {"mode": "RUN"})
    server.live.publish("config", {"joints": ["joint1"]})
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
    conn.request("GET", "/events")
    reply = conn.getresponse()
    assert reply.status == 200 and reply.getheader("Content-Type") == "text/event-stream"
    text = b""
    while text.count(b"\n\n") < 3:
        text += reply.read1(4096)
    blocks = text.decode().split("\n\n")
    assert blocks[0].startswith("retry:")
    assert blocks[1] == 'event: config\ndata: {"joints":["joint1"]}'  # config first, whatever the order
    assert blocks[2] == 'event: status\ndata: {"mode":"RUN"}'
    server.live.publish("status", {"mode": "SAFE"})
    while b"SAFE" not in text:
        text += reply.read1(4096)
    conn.close()
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
    conn.request("GET", "/")
    page = conn.getresponse().read().decode()
    assert 'src="/app.js"' in page and 'data-command="estop"' in page


# ----------------------------------------------------------------------------- the page on a rig
RIG = """
[rig]
processes = ["leader", "haptics", "inference", "logger", "viewer"]
[safety]
startup_grace_s = 40.0
[leader]
device = "emulated"
# Two shared cores and a browser: a CPU stall must not trip the emulated motors' timeout.
motor_command_timeout_ms = 1000.0
[leader.hand]
script = "sine"
[inference]
predictor = "replay"
[inference.replay]
episode = "{episode}"
[viewer]
host = "127.0.0.1"
port = {port}
"""


@pytest.fixture(scope="module")
def browser():
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.skip(NO_BROWSER)
    webdriver = pytest.importorskip("selenium.webdriver", reason=NO_BROWSER)
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="hw-chromium-")
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", "--window-size=1280,1000", f"--user-data-dir={profile}"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(30)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def rig(tmp_path_factory, browser):
    # The browser starts first: its start-up is the heaviest CPU spike of the test.
    tmp = tmp_path_factory.mktemp("viewer")
    episode = write_replay_episode(tmp / "replay.mcap", steps=80)
    port = free_port()
    rig = make_rig(tmp, RIG.format(episode=episode, port=port), "viewer")
    rig["url"] = f"http://127.0.0.1:{port}/"
    proc = start_rig(rig)
    watch = StatusWatch(rig)
    try:
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        rig["watch"] = watch
        yield rig
    finally:
        watch.close()
        output = stop(proc)
    assert proc.returncode == 0, output
    log = (rig["out"] / "logs" / "viewer.log").read_text()
    assert f"operator view: {rig['url']}" in log


def text(driver, element_id):
    from selenium.webdriver.common.by import By

    return driver.find_element(By.ID, element_id).text


def press(driver, key):
    from selenium.webdriver.common.action_chains import ActionChains

    ActionChains(driver).send_keys(key).perform()


def click(driver, command):
    from selenium.webdriver.common.by import By

    driver.find_element(By.CSS_SELECTOR, f'button[data-command="{command}"]').click()


def banner(driver):
    return text(driver, "mode")


def frames_and_torques_move(driver, timeout_s=20):
    """The frame's step and the torque values change while we watch."""
    assert wait_for(lambda: text(driver, "frame-step").isdigit(), timeout_s), "no frame shown"
    step, tau = text(driver, "frame-step"), [text(driver, f"tau-{i}") for i in range(8)]
    assert wait_for(lambda: text(driver, "frame-step") not in ("–", step), timeout_s), "frames froze"
    assert wait_for(lambda: [text(driver, f"tau-{i}") for i in range(8)] != tau, timeout_s), "torques froze"


def viewer_events(rig):
    """(file, [kinds]) of the page's episode events in each finished episode file."""
    out = []
    for path in sorted(rig["out"].glob("*.mcap")):
        ep = read_episode(path)
        if ep.complete and "/episode/event" in ep.topics():
            kinds = [b["kind"] for _, b in ep.messages("/episode/event") if b["header"]["source"] == "viewer"]
            out.append((path.name, kinds))
    return out


def wait_run(rig):
    assert rig["watch"].wait_mode({"RUN"}, 30), rig["watch"].last


def test_page_shows_live_frames_torques_and_the_mode(rig, browser):
    browser.get(rig["url"])
    frames_and_torques_move(browser)
    assert browser.execute_script("return document.getElementById('frame').src").startswith("data:image/jpeg;base64,")
    assert browser.execute_script("return config.clamp_nm") == [6.0, 6.0, 4.0, 4.0, 1.5, 1.5, 1.5, 1.0]
    assert wait_for(lambda: banner(browser) == "RUN", 45), banner(browser)  # a loaded machine may restart a process first
    processes = text(browser, "status-processes")
    assert "inference" in processes and "viewer" in processes and "DOWN" not in processes
    assert text(browser, "driver").startswith("the operator at the leader")


def test_the_page_says_who_drives():
    from hw_core.config import load_task
    from hw_core.viewer.live import page_config

    assert page_config(load_task("wipe_policy"))["driver"] == "the policy models/policies/wipe/policy.pt"
    assert page_config(load_task("demo"))["driver"] == "the operator at the leader (emulated hand: pose)"
    replay = load_task("demo", {"rig.processes": ["inference", "viewer"]})
    assert page_config(replay)["driver"].startswith("nobody")


def test_clicks_and_shortcuts_record_episode_events(rig, browser):
    wait_run(rig)
    for command in ("start", "success", "stop"):
        click(browser, command)
        assert wait_for(lambda: text(browser, "last-command").endswith(f"episode {command}"), 10)
    assert wait_for(lambda: any(k == ["start", "success", "stop"] for _, k in viewer_events(rig)), 20), \
        viewer_events(rig)
    for key, kind in (("s", "start"), ("r", "reset"), ("n", "fail"), ("e", "stop")):
        press(browser, key)
        assert wait_for(lambda: text(browser, "last-command").endswith(f"episode {kind}"), 10)
    assert wait_for(lambda: any(k == ["start", "reset", "fail", "stop"] for _, k in viewer_events(rig)), 20), \
        viewer_events(rig)
    assert text(browser, "episode-label") == "fail" and text(browser, "episode-recording") == "no"


def test_feedback_switch_from_the_page(rig, browser):
    wait_run(rig)
    watch = rig["watch"]
    click(browser, "feedback_off")
    assert wait_for(lambda: watch.mode() and not watch.last.feedback_enabled, 10)
    assert wait_for(lambda: text(browser, "status-feedback") == "off", 10)
    press(browser, "f")
    assert wait_for(lambda: watch.mode() and watch.last.feedback_enabled, 10)
    assert wait_for(lambda: text(browser, "status-feedback") == "on", 10)


def test_estop_shows_on_the_banner_until_released(rig, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    wait_run(rig)
    press(browser, Keys.SPACE)
    assert rig["watch"].wait_mode({"ESTOP"}, 10)
    assert wait_for(lambda: banner(browser) == "ESTOP", 10), banner(browser)
    assert "mode-ESTOP" in browser.find_element(By.ID, "banner").get_attribute("class")
    click(browser, "release_estop")
    assert rig["watch"].wait_mode({"RUN"}, 20)
    assert wait_for(lambda: banner(browser) == "RUN", 45), banner(browser)  # a loaded machine may restart a process first
    press(browser, Keys.ESCAPE)
    assert rig["watch"].wait_mode({"ESTOP"}, 10)
    press(browser, "u")
    assert rig["watch"].wait_mode({"RUN"}, 20)


def test_reload_and_a_second_tab_keep_working(rig, browser):
    wait_run(rig)
    browser.refresh()
    frames_and_torques_move(browser)
    first = browser.current_window_handle
    browser.switch_to.new_window("tab")
    try:
        browser.get(rig["url"])
        frames_and_torques_move(browser)
        press(browser, "o")
        assert wait_for(lambda: text(browser, "status-feedback") == "off", 10)
        browser.switch_to.window(first)
        assert wait_for(lambda: text(browser, "status-feedback") == "off", 10)  # both tabs see it
        press(browser, "f")
        assert wait_for(lambda: text(browser, "status-feedback") == "on", 10)
        frames_and_torques_move(browser)  # (with feedback off the rendered torque is zero)
    finally:
        for handle in browser.window_handles:
            if handle != first:
                browser.switch_to.window(handle)
                browser.close()
        browser.switch_to.window(first)


def test_a_hung_inference_shows_degraded_then_safe(rig, browser):
    from selenium.webdriver.common.by import By

    wait_run(rig)
    assert wait_for(lambda: banner(browser) == "RUN", 45)
    pid = child_pid(rig, "inference")
    seen = set()
    os.kill(pid, signal.SIGSTOP)
    try:
        assert wait_for(lambda: seen.add(banner(browser)) or "SAFE" in seen, 15), seen
        assert "mode-SAFE" in browser.find_element(By.ID, "banner").get_attribute("class")
        assert "inference" in text(browser, "reason")
    finally:
        os.kill(pid, signal.SIGCONT)
    assert rig["watch"].wait_mode({"RUN"}, 30)
    assert wait_for(lambda: banner(browser) == "RUN", 45), banner(browser)  # a loaded machine may restart a process first


def test_foxglove_live_streams_frames_and_torques_to_a_websocket_client():
    """A Foxglove WebSocket client (the `websockets` package of the test extra) sees the
    recorded channels advertised, subscribes, and receives the predicted frame and the torque
    command as Foxglove message data (opcode 1: subscription id, log time, payload)."""
    from websockets.sync.client import connect
    from hw_core.viewer.foxglove_live import FoxgloveLive
    from schemas import Prediction, TorqueCommand

    def send_both(fox):
        fox.send("world/prediction", Prediction(
            step=1, frame_format="jpeg", width=8, height=8, frame=b"\xff\xd8", tau_hat=[0.0] * 8,
            action=[0.0] * 8, latency_ms=1.0, predictor="replay", model_id="test"))
        fox.send("leader/torque_cmd", TorqueCommand(tau=[0.1] * 8, step=1, feedback_on=True))

    port = free_port()
    fox = FoxgloveLive("127.0.0.1", port)
    try:
        send_both(fox)  # creates the channels, which the server then advertises
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            advertised = {}
            while len(advertised) < 3:
                message = ws.recv(timeout=5)
                if isinstance(message, str) and json.loads(message).get("op") == "advertise":
                    advertised.update({c["topic"]: c for c in json.loads(message)["channels"]})
            topic_of_subscription = {n: topic for n, topic in enumerate(sorted(advertised))}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": n, "channelId": advertised[topic]["id"]}
                for n, topic in topic_of_subscription.items()]}))
            received = {}
            # Only messages logged after the subscription reach the client: log again until
            # each channel has delivered one (bounded by the attempts, not by a clock).
            for _ in range(200):
                send_both(fox)
                try:
                    message = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                if isinstance(message, bytes) and message[0] == 1:
                    subscription = int.from_bytes(message[1:5], "little")
                    received[topic_of_subscription[subscription]] = message[13:]
                if len(received) == 3:
                    break
    finally:
        fox.close()
    assert {t: c["schemaName"] for t, c in advertised.items()} == {
        "/world/prediction": "hw.Prediction",
        "/world/prediction/frame": "foxglove.CompressedImage",
        "/leader/torque_cmd": "hw.TorqueCommand"}
    assert set(received) == set(advertised), sorted(received)
    frame = json.loads(received["/world/prediction/frame"])
    assert frame["format"] == "jpeg" and frame["data"]
    torque = json.loads(received["/leader/torque_cmd"])
    assert torque["tau"] == [0.1] * 8 and torque["feedback_on"] is True
