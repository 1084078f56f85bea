"""The ACT policy (hw_core/policy): shapes, the CVAE/KL path, temporal ensembling, training,
resume, the data it reads (play MCAPs, demonstration exports) and the runner's limits.

Tiny configs only: each test runs in seconds on one core.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from hw_core.policy.act import ACTPolicy, frames_to_input
from hw_core.policy.checkpoint import PolicyFileError, load_policy, read_checkpoint
from hw_core.policy.config import PolicyConfig, TrainConfig, tiny
from hw_core.policy.data import ChunkSamples, PolicyDataError, PolicyEpisode, load_episodes
from hw_core.policy.ensemble import TemporalEnsembler
from hw_core.policy.latent import kl_divergence
from hw_core.policy.train import train_policy
from tests.rig import REPO

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


def batch(cfg, b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = cfg.image_size
    pad = torch.zeros(b, cfg.chunk, dtype=torch.bool)
    pad[0, -1] = True
    return (torch.rand(b, 3, s, s, generator=g) * 2 - 1, torch.randn(b, 8, generator=g),
            torch.randn(b, 8, generator=g), torch.randn(b, cfg.chunk, 8, generator=g), pad)


# ----------------------------------------------------------------------------- shapes
@pytest.mark.parametrize("overrides", [{}, {"image_only": True}, {"image_size": 128, "token_grid": 4}])
def test_shapes(overrides):
    cfg = tiny(**overrides)
    policy = ACTPolicy(cfg)
    image, q, tau, actions, pad = batch(cfg)
    assert policy.image(image).shape == (3, cfg.token_grid ** 2, cfg.d_model)
    chunk, mu, logvar = policy(image, q, tau, actions, pad)
    assert chunk.shape == (3, cfg.chunk, 8) and mu.shape == logvar.shape == (3, cfg.latent_dim)
    out, none_mu, none_logvar = policy(image, q, tau)
    assert out.shape == (3, cfg.chunk, 8) and none_mu is None and none_logvar is None
    assert policy.predict(image, q, tau).shape == (3, cfg.chunk, 8)
    assert (policy.tau_in is None) == cfg.image_only


def test_image_only_ignores_torques_and_the_torque_policy_reads_them():
    image, q, tau, _, _ = batch(tiny())
    for image_only in (True, False):
        policy = ACTPolicy(tiny(image_only=image_only)).eval()
        a, b = policy.predict(image, q, tau), policy.predict(image, q, tau + 3.0)
        assert torch.equal(a, b) == image_only


def test_bgr_frames_become_the_input_range():
    frames = np.zeros((2, 64, 64, 3), np.uint8)
    frames[..., 0] = 255                       # blue channel of BGR
    x = frames_to_input(frames)
    assert x.shape == (2, 3, 64, 64) and x[:, 0].min() == 1.0 and x[:, 2].max() == -1.0


# ----------------------------------------------------------------------------- CVAE / KL
def test_kl_is_zero_at_the_prior_and_positive_elsewhere():
    zero = torch.zeros(4, 6)
    assert float(kl_divergence(zero, zero)) == pytest.approx(0.0, abs=1e-7)
    mu = torch.full((4, 6), 0.5)
    # KL(N(0.5, 1) || N(0, 1)) = 0.5 · 0.25 per dimension.
    assert float(kl_divergence(mu, zero)) == pytest.approx(6 * 0.125, rel=1e-5)
    assert float(kl_divergence(zero, torch.full((4, 6), 1.0))) > 0


def test_training_path_goes_through_the_latent_and_inference_uses_z_zero():
    cfg = tiny(kl_weight=1.0)
    policy = ACTPolicy(cfg)
    image, q, tau, actions, pad = batch(cfg)
    loss, parts = policy.loss(image, q, tau, actions, pad)
    loss.backward()
    assert parts["kl"] > 0 and parts["loss"] == pytest.approx(parts["l1"] + parts["kl"], rel=1e-5)
    # The CVAE encoder is trained (the KL and the decoder's use of z reach it).
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.latent.out.parameters())
    # Inference: z = 0, deterministic, and the same as decoding with z = 0 by hand.
    policy.eval()
    a, b = policy.predict(image, q, tau), policy.predict(image, q, tau)
    assert torch.equal(a, b)
    with torch.no_grad():
        by_hand = policy.chunk_rad(q, policy.decode(image, policy.norm_q(q), (tau - policy.tau_mean) / policy.tau_std,
                                                    torch.zeros(3, cfg.latent_dim)))
    assert torch.allclose(a, by_hand)


def test_padded_chunk_entries_do_not_count():
    cfg = tiny(kl_weight=0.0)
    policy = ACTPolicy(cfg).eval()
    image, q, tau, actions, pad = batch(cfg)
    torch.manual_seed(1)
    _, a = policy.loss(image, q, tau, actions, pad)
    changed = actions.clone()
    changed[0, -1] += 100.0                    # a padded entry
    torch.manual_seed(1)
    policy.latent.eval()
    _, b = policy.loss(image, q, tau, changed, pad)
    assert a["l1"] == pytest.approx(b["l1"], rel=1e-6)


def test_delta_targets_are_offsets_from_q_and_chunk_rad_inverts_them():
    cfg = tiny()
    assert cfg.action_mode == "delta"
    policy = ACTPolicy(cfg)
    image, q, tau, actions, pad = batch(cfg)
    mean, std = torch.randn(cfg.chunk, 8) * 0.01, torch.rand(cfg.chunk, 8) * 0.05 + 0.01
    policy.set_normalisation(np.zeros(8), np.ones(8), np.zeros(8), np.ones(8), mean, std)
    target = policy.target_n(q, actions)
    torch.testing.assert_close(target, (actions - q[:, None] - mean) / std)
    torch.testing.assert_close(policy.chunk_rad(q, target), actions)
    # The same head output means the same motion from wherever the arm is: the chunk moves with q.
    out = torch.zeros(1, cfg.chunk, 8)
    torch.testing.assert_close(policy.chunk_rad(q[:1] + 0.3, out) - policy.chunk_rad(q[:1], out),
                               torch.full((1, cfg.chunk, 8), 0.3))
    # An absolute policy's target is the chunk normalised like q, whatever q is.
    absolute = ACTPolicy(tiny(action_mode="absolute"))
    torch.testing.assert_close(absolute.target_n(q, actions), absolute.target_n(q + 1.0, actions))
    assert not hasattr(absolute, "delta_std")
    with pytest.raises(Exception, match="action_mode"):
        tiny(action_mode="velocity")


def test_episodes_without_torque_train_an_image_only_policy_and_are_refused_otherwise():
    """Demonstrations made inside a vision-only world model have no torque (NaN): an image-only
    policy does not read it and learns from every step; a torque-conditioned one is told why not."""
    ep = synthetic_episodes(1, steps=8)[0]
    ep.tau[:] = np.nan
    samples = ChunkSamples([ep], chunk=4, reads_torque=False)
    assert len(samples) == 7 and not samples.tau.any()
    with pytest.raises(PolicyDataError, match="no torque at any step.*--image-only"):
        ChunkSamples([ep], chunk=4)
    assert len(ChunkSamples(synthetic_episodes(1, steps=8), chunk=4)) == 7


def test_the_offset_normalisation_is_per_chunk_step_over_real_entries():
    ep = synthetic_episodes(1, steps=8)[0]
    samples = ChunkSamples([ep], chunk=4)
    norm = samples.normalisation()
    assert norm["delta_mean"].shape == norm["delta_std"].shape == (4, 8)
    # Step i of the chunk: the offset of the command i + 1 steps ahead, padding left out.
    first = np.stack([ep.actions[j + 1] - ep.q[j] for j in range(7)])
    np.testing.assert_allclose(norm["delta_mean"][0], first.mean(0), rtol=1e-5, atol=1e-7)
    last = np.stack([ep.actions[j + 4] - ep.q[j] for j in range(4)])
    np.testing.assert_allclose(norm["delta_std"][3], last.std(0), rtol=1e-4, atol=1e-7)
    assert np.all(np.abs(norm["delta_mean"][3]) > np.abs(norm["delta_mean"][0]))   # further ahead, further away


def test_a_joint_that_never_moves_in_the_data_gets_the_floor_std():
    """wipe's gripper is constant in the demonstrations: a world whose gripper sits 0.013 rad
    away must not be several stds out of the data (it kept the first delta policy off the board)."""
    ep = synthetic_episodes(1, steps=12)[0]
    ep.q[:, 7] = ep.actions[:, 7] = -0.29
    ep.tau[:, 7] = 0.35
    cfg = tiny()
    policy = ACTPolicy(cfg)
    policy.set_normalisation(**ChunkSamples([ep], cfg.chunk).normalisation())
    assert float(policy.q_std[7]) == pytest.approx(cfg.min_q_std) and cfg.min_q_std >= 0.05
    assert float(policy.tau_std[7]) == pytest.approx(cfg.min_tau_std) and cfg.min_tau_std >= 0.2
    shifted = policy.norm_q(torch.tensor([[0.0] * 7 + [-0.277]])) - policy.norm_q(torch.tensor([[0.0] * 7 + [-0.29]]))
    assert abs(float(shifted[0, 7])) < 0.3


def test_shifted_frames_move_each_sample_within_the_bound():
    from hw_core.policy.train import shift_frames

    image = torch.zeros(16, 3, 16, 16)
    image[:, :, 8, 8] = 1.0                                   # one bright pixel at the centre
    gen = torch.Generator().manual_seed(0)
    moved = shift_frames(image, 2, gen)
    assert moved.shape == image.shape
    where = [tuple(int(v) for v in torch.nonzero(m[0])[0]) for m in moved]
    assert all(abs(y - 8) <= 2 and abs(x - 8) <= 2 for y, x in where)
    assert len(set(where)) > 1                                # each sample its own shift
    assert shift_frames(image, 0, gen) is image


def test_a_policy_saved_before_action_modes_loads_as_absolute(tmp_path):
    from hw_core.policy.checkpoint import save_checkpoint

    old = ACTPolicy(tiny(action_mode="absolute"))
    path = save_checkpoint(tmp_path / "old.pt", old, step=3)
    blob = torch.load(path, weights_only=True)
    del blob["config"]["action_mode"], blob["config"]["min_delta_std"]       # as written before they existed
    torch.save(blob, path)
    policy, _ = load_policy(path)
    assert policy.cfg.action_mode == "absolute"
    image, q, tau, _, _ = batch(old.cfg)
    torch.testing.assert_close(policy.predict(image, q, tau), old.eval().predict(image, q, tau))


# ----------------------------------------------------------------------------- temporal ensembling
def test_temporal_ensembling_on_a_synthetic_chunk_sequence():
    k, m = 3, 0.5
    ens = TemporalEnsembler(k, m)
    # Chunk made at step t: c_t[i] = 100 t + 10 (t + 1 + i) — the target step is readable.
    def chunk(t):
        return np.array([[100 * t + 10 * (t + 1 + i)] for i in range(k)], float)
    w = np.exp(-m * np.arange(k))
    expected = [
        chunk(0)[0, 0],                                                             # only c_0 says step 1
        (w[0] * chunk(0)[1, 0] + w[1] * chunk(1)[0, 0]) / w[:2].sum(),              # c_0 (oldest), c_1
        (w[0] * chunk(0)[2, 0] + w[1] * chunk(1)[1, 0] + w[2] * chunk(2)[0, 0]) / w.sum(),
        (w[0] * chunk(1)[2, 0] + w[1] * chunk(2)[1, 0] + w[2] * chunk(3)[0, 0]) / w.sum(),  # c_0 gone
    ]
    got = [ens.add(chunk(t))[0] for t in range(4)]
    assert got == pytest.approx(expected, rel=1e-12)
    # m = 0: the plain mean; a constant plan gives that constant; reset forgets.
    flat = TemporalEnsembler(k, 0.0)
    flat.add(np.zeros((k, 1)))
    assert flat.add(np.full((k, 1), 6.0))[0] == pytest.approx(3.0)
    flat.reset()
    assert flat.add(np.full((k, 1), 6.0))[0] == 6.0
    with pytest.raises(ValueError):
        flat.add(np.zeros((k + 1, 1)))


# ----------------------------------------------------------------------------- data
def synthetic_episodes(n_episodes=4, steps=30, size=64, seed=0):
    """Episodes whose next command follows from what is seen: q moves toward a target drawn
    per episode, and the frame's brightness says where the target is."""
    rng = np.random.default_rng(seed)
    episodes = []
    for e in range(n_episodes):
        target = rng.uniform(-1, 1, 8)
        q = np.zeros((steps, 8), np.float32)
        for j in range(1, steps):
            q[j] = q[j - 1] + 0.2 * (target - q[j - 1])
        frames = np.zeros((steps, size, size, 3), np.uint8)
        frames[:] = np.uint8(128 + 100 * target[0])
        tau = (0.5 * q + 0.1).astype(np.float32)
        episodes.append(PolicyEpisode(f"synthetic_{e}", "play", frames, q, tau, q.copy()))
    return episodes


def test_an_idle_start_is_left_out_but_for_the_steps_just_before_the_move():
    from hw_core.policy.data import IDLE_KEPT, trim_idle_start

    ep = synthetic_episodes(1, steps=30)[0]
    idle = 12
    for name in ("frames", "q", "tau", "actions"):
        arr = getattr(ep, name)
        setattr(ep, name, np.concatenate([np.repeat(arr[:1], idle, axis=0), arr]))  # waits 12 steps first
    moved = int(np.argmax(np.abs(ep.actions - ep.actions[0]).max(axis=1) >= 0.05))
    trimmed = trim_idle_start(ep, 0.05)
    assert len(trimmed.actions) == len(ep.actions) - (moved - IDLE_KEPT)
    np.testing.assert_array_equal(trimmed.actions, ep.actions[moved - IDLE_KEPT:])
    assert len(trimmed.frames) == len(trimmed.q) == len(trimmed.tau) == len(trimmed.actions)
    assert trim_idle_start(ep, 0.0) is ep                        # 0: every step kept
    still = synthetic_episodes(1, steps=5)[0]
    still.actions[:] = still.actions[0]
    assert trim_idle_start(still, 0.05) is still                 # never moves: kept whole


def test_chunk_samples_take_the_next_k_commands_and_pad_the_end():
    ep = synthetic_episodes(1, steps=6)[0]
    samples = ChunkSamples([ep], chunk=4)
    assert len(samples) == 5                                    # every step with a next command
    np.testing.assert_array_equal(samples.chunks[0], ep.actions[1:5])
    np.testing.assert_array_equal(samples.pad[3], [False, False, True, True])   # step 3: 4, 5, then padding
    np.testing.assert_array_equal(samples.q[2], ep.q[2])


def write_play_episode(path, steps=20):
    """A play episode as the sim writes one: head camera, /follower/cmd, /follower/state."""
    from hw_core.camera import TestPattern, encode_jpeg
    from hw_core.data.episode_writer import EpisodeWriter
    from schemas import CompressedImage, Header, JointCommand, JointState
    from schemas.logform import log_records

    pattern = TestPattern(64, 64)
    t0, period = 1_700_000_000_000_000_000, 100_000_000
    with EpisodeWriter(path, {"task": "test"}) as writer:
        for k in range(steps):
            t = t0 + k * period
            header = Header(seq=k, source="sim", stamp_ns=t)
            q = [0.01 * k + 0.1 * j for j in range(8)]
            msgs = [("/camera/head/image", CompressedImage(camera="head", format="jpeg", width=64, height=64,
                                                          frame_index=k, data=encode_jpeg(pattern.read(k), 64, 64, 80),
                                                          header=header)),
                    ("/follower/cmd", JointCommand(q=q, header=header)),
                    ("/follower/state", JointState(role="follower", q=q, dq=[0.0] * 8,
                                                   tau=[0.2 * j + 0.01 * k for j in range(8)], tau_cmd=[0.0] * 8,
                                                   motor_state=[1] * 8, enabled=True, header=header))]
            for topic, msg in msgs:
                for record in log_records(topic, msg):
                    writer.write(record, log_time_ns=t, publish_time_ns=t)
    return path


def test_play_episodes_and_demonstration_exports_load(tmp_path):
    from hw_core.data.demos import Demonstration, export

    play = tmp_path / "play"
    play.mkdir()
    write_play_episode(play / "a.mcap")
    (ep,) = load_episodes(play, 64)
    assert ep.kind == "play" and ep.frames.shape[1:] == (64, 64, 3) and len(ep.frames) >= 18
    np.testing.assert_allclose(ep.tau[5], [0.2 * j + 0.05 for j in range(8)], atol=1e-5)
    np.testing.assert_allclose(ep.q, ep.actions)

    n = 12
    rgb = np.zeros((n, 32, 32, 3), np.uint8)
    rgb[..., 0] = 200                                            # red in RGB
    state = np.tile(np.linspace(0, 1, n, dtype=np.float32)[:, None], (1, 8))
    demo = Demonstration(episode_id="d0", task="wipe", source="x.mcap", label="success", events=[],
                         step=np.arange(n), t_s=np.arange(n) * 0.1, frame=rgb, command=state, state=state,
                         tau_hat=np.full((n, 8), 0.7, np.float32), tau_render=np.zeros((n, 8), np.float32),
                         feedback_on=np.ones(n, bool), feedback_enabled=np.ones(n, bool),
                         mode=np.array(["RUN"] * n))
    export([demo], tmp_path / "demos", "npz")
    (d,) = load_episodes(tmp_path / "demos", 64, label="success")
    assert d.kind == "demonstration" and d.label == "success" and d.frames.shape == (n, 64, 64, 3)
    assert d.frames[..., 2].min() >= 190 and d.frames[..., 0].max() == 0   # BGR now: red is the last channel
    np.testing.assert_allclose(d.tau, 0.7)
    np.testing.assert_allclose(d.q, state)


def test_dev_and_test_seed_episodes_are_refused(tmp_path):
    from hw_core.policy.data import PolicyDataError

    write_play_episode(tmp_path / "wipe_s1000_e0000.mcap", steps=4)
    with pytest.raises(PolicyDataError, match="development/test"):
        load_episodes(tmp_path, 64)


# ----------------------------------------------------------------------------- training
def test_a_few_steps_reduce_the_loss_and_resume_continues_the_count(tmp_path):
    episodes = synthetic_episodes()
    cfg = tiny(kl_weight=1.0)
    tc = TrainConfig(steps=60, batch_size=16, lr=2e-3, checkpoint_every=30, val_fraction=0.25)
    path = train_policy(None, tmp_path / "run", cfg, tc, episodes=episodes, log=lambda m: None, progress=False)
    blob = read_checkpoint(path)
    assert blob["step"] == 60 and blob["history"]["val_step"] == [30, 60]
    losses = blob["history"]["loss"]
    assert np.mean(losses[-2:]) < 0.7 * np.mean(losses[:2]), losses
    assert (tmp_path / "run" / "policy.json").exists()
    # Resume to 80 in all: the step count, the history and the optimiser go on.
    tc2 = TrainConfig(steps=80)
    path2 = train_policy(None, tmp_path / "run", resume=path, train_cfg=tc2, episodes=episodes,
                         log=lambda m: None, progress=False)
    blob2 = read_checkpoint(path2)
    assert blob2["step"] == 80 and blob2["history"]["step"][:6] == blob["history"]["step"]
    assert blob2["history"]["step"][-1] == 80 and blob2["train"]["batch_size"] == 16   # the saved settings
    policy, _ = load_policy(path2)
    assert policy.cfg == cfg and not policy.training
    # A checkpoint written before idle starts were left out goes on training on them.
    older = read_checkpoint(path2)
    del older["train"]["idle_start_rad"]
    torch.save(older, tmp_path / "older.pt")
    path3 = train_policy(None, tmp_path / "run3", resume=tmp_path / "older.pt", train_cfg=TrainConfig(steps=82),
                         episodes=episodes, log=lambda m: None, progress=False)
    assert read_checkpoint(path3)["train"]["idle_start_rad"] == 0.0
    with pytest.raises(Exception, match="already"):
        train_policy(None, tmp_path / "run", resume=path2, train_cfg=TrainConfig(steps=50), episodes=episodes,
                     log=lambda m: None, progress=False)


def test_a_shipped_policy_acts_as_its_checkpoint_without_the_resume_state(tmp_path):
    from hw_core.policy.checkpoint import ship_policy
    from hw_core.policy.train import PolicyTrainingError

    episodes = synthetic_episodes()
    path = train_policy(None, tmp_path / "run", tiny(), TrainConfig(steps=4, batch_size=8), episodes=episodes,
                        log=lambda m: None, progress=False)
    shipped = ship_policy(path, tmp_path / "ship" / "policy.pt")
    blob = read_checkpoint(shipped)
    assert "optimizer" not in blob and "rng" not in blob and blob["step"] == 4
    assert blob["model"]["head.weight"].dtype == torch.float16
    assert blob["model"]["q_mean"].dtype == torch.float32          # the normalisation keeps its precision
    original, _ = load_policy(path)
    copy, _ = load_policy(shipped)
    assert next(copy.parameters()).dtype == torch.float32           # run in float32
    size = original.cfg.image_size
    image, q, tau = torch.rand(2, 3, size, size), torch.randn(2, 8) * 0.1, torch.randn(2, 8)
    np.testing.assert_allclose(copy.predict(image, q, tau), original.predict(image, q, tau), atol=2e-2)
    with pytest.raises(PolicyTrainingError, match="no optimiser state"):
        train_policy(None, tmp_path / "again", resume=shipped, train_cfg=TrainConfig(steps=8), episodes=episodes,
                     log=lambda m: None, progress=False)
    with pytest.raises(PolicyFileError, match="over its own training checkpoint"):
        ship_policy(path, path)
    assert "optimizer" in read_checkpoint(path)                     # the training checkpoint untouched
    assert sorted(p.name for p in (tmp_path / "ship").iterdir()) == ["policy.pt"]  # no temporary left


def test_a_world_model_file_is_not_a_policy(tmp_path):
    bad = tmp_path / "model.pt"
    torch.save({"format": "something else"}, bad)
    with pytest.raises(PolicyFileError, match="not a HapticWorld policy"):
        read_checkpoint(bad)
    with pytest.raises(PolicyFileError, match="no such"):
        read_checkpoint(tmp_path / "none.pt")


def test_the_cli_trains_with_a_progress_bar_and_resumes(tmp_path):
    data = tmp_path / "play"
    data.mkdir()
    write_play_episode(data / "a.mcap")
    write_play_episode(data / "b.mcap")
    base = [sys.executable, "-m", "tools.cli", "train", "policy", "--data", str(data), "--out", str(tmp_path / "p"),
            "--batch-size", "4"]
    out = subprocess.run(base + ["--steps", "3", "--config", "tiny", "--shift-px", "2", "--action-mode", "absolute"],
                         cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    assert "3/3" in out.stderr and "saved" in out.stderr
    blob = read_checkpoint(tmp_path / "p" / "policy.pt")
    assert blob["train"]["shift_px"] == 2 and blob["config"]["action_mode"] == "absolute"
    out = subprocess.run(base + ["--steps", "3", "--shift-px", "20"], cwd=REPO, capture_output=True, text=True,
                         timeout=240)
    assert out.returncode == 2 and "--shift-px" in out.stderr
    out = subprocess.run(base + ["--steps", "5", "--resume", str(tmp_path / "p" / "policy.pt"), "--image-only"],
                         cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 2 and "--image-only" in out.stderr          # the variant is the checkpoint's
    out = subprocess.run(base + ["--steps", "5", "--resume", str(tmp_path / "p" / "policy.pt"), "--shift-px", "1"],
                         cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 2 and "--shift-px" in out.stderr
    out = subprocess.run(base + ["--steps", "5", "--resume", str(tmp_path / "p" / "policy.pt"), "--instruction-film"],
                         cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 2 and "--instruction-film" in out.stderr
    out = subprocess.run(base + ["--steps", "5", "--resume", str(tmp_path / "p" / "policy.pt")],
                         cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    assert read_checkpoint(tmp_path / "p" / "policy.pt")["step"] == 5
    assert json.loads((tmp_path / "p" / "policy.json").read_text())["step"] == 5


# ----------------------------------------------------------------------------- the runner
def test_runner_ensembles_and_keeps_commands_within_limits(tmp_path):
    from hw_core.policy.checkpoint import save_checkpoint
    from hw_core.policy.runner import PolicyRunner

    policy = ACTPolicy(tiny())
    with torch.no_grad():
        policy.head.bias.fill_(50.0)                           # a policy that asks for 50 rad
    path = save_checkpoint(tmp_path / "p.pt", policy, step=7)
    runner = PolicyRunner(path, lower=np.full(8, -1.0), upper=np.full(8, 1.0), max_step_rad=0.3)
    frame = np.zeros((48, 48, 3), np.uint8)                   # resized to the policy's size
    first = runner.step(frame, np.zeros(8), np.zeros(8))
    np.testing.assert_allclose(first, 0.3)                     # one step from q
    second = runner.step(frame, first, np.zeros(8))
    np.testing.assert_allclose(second, 0.6)
    for _ in range(3):
        last = runner.step(frame, second, np.zeros(8))
    np.testing.assert_allclose(last, 1.0)                      # the joint limit
    assert runner.name == "p.pt@7"
    with pytest.raises(ValueError):
        runner.step(frame, np.full(8, np.nan), np.zeros(8))


def test_the_policy_layer_loads_neither_zenoh_nor_python_can():
    from tests.test_dependencies import loaded_after_import

    loaded = loaded_after_import(["hw_core.policy.train", "hw_core.policy.runner", "hw_core.policy.data"])
    assert not {"zenoh", "can"} & loaded
