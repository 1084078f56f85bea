"""The world model's dataset: MCAP play episodes → grid, windows, normalisation, split, cache.

Also home of the helpers the other model tests share: a test-only `micro` model config and
small play episodes written with the project's own EpisodeWriter.
"""

from __future__ import annotations

import dataclasses
import shutil

import cv2
import numpy as np
import pytest

from hw_core.model.config import (
    AutoencoderConfig, DataConfig, DynamicsConfig, ModelConfig, TrainConfig,
)
from hw_core.model.dataset import DatasetError, PlayDataset, list_episodes, split_names

T0_NS = 1_700_000_000_000_000_000


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """The model tests' tensors are small: one torch thread is faster than two that wait for
    each other whenever another process holds a core. Restored afterwards."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# ----------------------------------------------------------------------------- helpers
def micro_config(window: int = 4, torque_head: bool = True) -> ModelConfig:
    """A model small enough for a test to train in seconds: 32×32 frames, 8×8 latents."""
    cfg = ModelConfig(
        name="micro",
        data=DataConfig(window=window, val_fraction=0.3),
        autoencoder=AutoencoderConfig(image_size=32, encoder_width=8, decoder_channels=8, decoder_mult=(1, 2),
                                      decoder_res_blocks=1, decoder_attention_ds=(2,), decoder_head_channels=8,
                                      decoder_injection="light", decoder_train_steps=2, decoder_sample_steps=1),
        dynamics=DynamicsConfig(latent_size=8, dim=8, mult=(1, 2), res_blocks=1, heads=2, head_dim=8,
                                linear_attention_levels=(0,), spatial_attention_levels=(0, 1),
                                temporal_attention_levels=(0, 1), emb_dim=16, action_hidden=(16,), action_history=2,
                                torque_head=torque_head, torque_hidden=16),
        train_autoencoder=TrainConfig(lr=2e-3, warmup_steps=1, batch_size=8, steps=20, checkpoint_every=10,
                                      log_every=5, val_every=10, val_batches=1),
        train_dynamics=TrainConfig(lr=2e-3, warmup_steps=1, batch_size=4, steps=20, checkpoint_every=10,
                                   log_every=5, val_every=10, val_batches=1),
    )
    cfg.validate()
    return cfg


def joint_path(k: np.ndarray, phase: float) -> np.ndarray:
    """Smooth commanded positions (K, 8) for time index k (50 Hz)."""
    t = k / 50.0
    q = np.stack([0.6 * np.sin(0.7 * t * (j + 1) + phase + j) for j in range(8)], axis=-1)
    return q.astype(np.float64)


def render(q: np.ndarray, size: int) -> np.ndarray:
    """A frame that shows the arm's state: a disc placed by joints 1–2, a bar by joint 3."""
    image = np.full((size, size, 3), 40, np.uint8)
    cx = int(size / 2 + 0.35 * size * np.sin(q[0]))
    cy = int(size / 2 + 0.35 * size * np.sin(q[1]))
    cv2.circle(image, (cx, cy), max(2, size // 8), (30, 200, 240), -1)
    x = int(size / 2 + 0.4 * size * np.sin(q[2]))
    cv2.rectangle(image, (x - 1, 0), (x + 1, size - 1), (220, 80, 60), -1)
    return image


def write_play_episode(path, seconds: float = 3.0, phase: float = 0.0, image_size: int = 48,
                       action_topic: str = "/follower/cmd", image_hz: float = 15.0):
    """A play episode as the logger writes it: JPEG frames at `image_hz`, commands and
    follower states at 50 Hz. The follower lags the command; its torque is a PD term plus a
    gravity-like term, so torques depend on what the frames and commands show."""
    from hw_core.data.episode_writer import EpisodeWriter
    from schemas import CompressedImage, Header, JointCommand, JointState
    from schemas.logform import log_records

    steps = int(seconds * 50)
    k = np.arange(steps)
    q_cmd = joint_path(k, phase)
    q = joint_path(k - 5, phase)  # 0.1 s behind the command
    tau = 4.0 * (q_cmd - q) + 1.5 * np.sin(q) * np.linspace(1.0, 0.2, 8)
    with EpisodeWriter(path, {"task": "test"}) as writer:
        def put(topic, msg, t):
            for record in log_records(topic, msg):
                writer.write(record, log_time_ns=t, publish_time_ns=t)

        image_period = 1 / image_hz
        next_image = 0.0
        for i in range(steps):
            t = T0_NS + int(i * 20_000_000)
            if i / 50.0 >= next_image - 1e-9:
                ok, jpeg = cv2.imencode(".jpg", render(q[i], image_size), [cv2.IMWRITE_JPEG_QUALITY, 90])
                assert ok
                put("/camera/head/image", CompressedImage(
                    camera="head", format="jpeg", width=image_size, height=image_size, frame_index=i,
                    data=jpeg.tobytes(), header=Header(seq=i, source="camera", stamp_ns=t)), t)
                next_image += image_period
            if action_topic == "/follower/cmd":
                put(action_topic, JointCommand(q=q_cmd[i].tolist(), header=Header(seq=i, source="teleop", stamp_ns=t)), t)
            else:
                put(action_topic, JointState(role="leader", q=q_cmd[i].tolist(), dq=[0.0] * 8, tau=[0.0] * 8,
                                             tau_cmd=[0.0] * 8, motor_state=[1] * 8, enabled=True,
                                             header=Header(seq=i, source="leader", stamp_ns=t)), t)
            put("/follower/state", JointState(role="follower", q=q[i].tolist(), dq=[0.0] * 8, tau=tau[i].tolist(),
                                              tau_cmd=[0.0] * 8, motor_state=[1] * 8, enabled=True,
                                              header=Header(seq=i, source="follower", stamp_ns=t)), t)
    return path


def write_play_directory(directory, count: int = 3, seconds: float = 3.0, **kwargs):
    directory.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        write_play_episode(directory / f"play_{i:02d}.mcap", seconds=seconds, phase=1.3 * i, **kwargs)
    return directory


# ----------------------------------------------------------------------------- tests
def test_episodes_become_a_10hz_grid_with_resized_frames(tmp_path):
    data = write_play_directory(tmp_path / "play", count=2, seconds=2.0)
    cfg = micro_config()
    ds = PlayDataset.from_directory(data, cfg.data, cfg.image_size, cache_dir=tmp_path / "cache")
    assert ds.names == ["play_00.mcap", "play_01.mcap"]
    # 2 s of data on a 10 Hz grid from the first to the last common stamp: 20 steps each.
    assert list(ds.lengths) == [20, 20]
    assert ds.frames.shape == (40, 32, 32, 3) and ds.frames.dtype == np.uint8
    assert ds.actions.shape == (40, 8) and ds.torques.shape == (40, 8)
    # Zero-order hold: step j carries the command logged at (or just before) 0.1·j s.
    expected = joint_path(np.arange(20) * 5, 0.0)
    np.testing.assert_allclose(ds.actions[:20], expected, atol=1e-6)
    # Frames show the state: the disc moves with joint 1, so frames differ along the episode.
    assert np.abs(ds.frames[0].astype(int) - ds.frames[10].astype(int)).mean() > 1.0


def test_windows_split_normalisation_and_cache(tmp_path):
    data = write_play_directory(tmp_path / "play", count=4, seconds=2.0)
    cfg = micro_config(window=4)
    ds = PlayDataset.from_directory(data, cfg.data, cfg.image_size, cache_dir=tmp_path / "cache")
    assert not ds.from_cache
    # Fixed split from the names: both sides non-empty, disjoint, and the same every time.
    assert ds.train_names and ds.val_names
    assert set(ds.train_names).isdisjoint(ds.val_names)
    assert split_names(ds.names, 0.3) == (ds.train_names, ds.val_names)
    # The copies of one episode (a play episode and its replays keep its file name) fall together.
    copies = [f"{folder}/{n}" for n in ds.names for folder in ("play", "free", "rearranged")]
    train, val = split_names(copies, 0.3)
    assert train and val
    assert {c.split("/")[1] for c in val}.isdisjoint(c.split("/")[1] for c in train)
    assert all(len([c for c in val if c.endswith("/" + n)]) in (0, 3) for n in ds.names)
    # Windows never cross an episode: 20 - 4 + 1 per episode.
    starts = ds.window_starts("train", 4)
    assert len(starts) == 17 * len(ds.train_names)
    for s in starts:
        k = np.searchsorted(ds.starts, s, side="right") - 1
        assert s + 4 <= ds.starts[k] + ds.lengths[k]
    stats = ds.normalisation()
    rows = ds.rows("train")
    np.testing.assert_allclose(stats.tau_mean, ds.torques[rows].mean(0), atol=1e-5)
    assert np.all(stats.tau_std > 0) and np.all(stats.action_std > 0)
    # The second read comes from the cache, with the same arrays.
    again = PlayDataset.from_directory(data, cfg.data, cfg.image_size, cache_dir=tmp_path / "cache")
    assert again.from_cache and again.fingerprint == ds.fingerprint
    np.testing.assert_array_equal(again.frames, ds.frames)
    # Changing the data changes the fingerprint (a new cache, never a stale one).
    shutil.copy(data / "play_00.mcap", data / "play_09.mcap")
    changed = PlayDataset.from_directory(data, cfg.data, cfg.image_size, cache_dir=tmp_path / "cache")
    assert not changed.from_cache and changed.fingerprint != ds.fingerprint
    assert len(changed.names) == 5


def test_leader_state_is_the_fallback_for_commands(tmp_path):
    data = tmp_path / "play"
    data.mkdir()
    write_play_episode(data / "leader_only.mcap", seconds=1.5, action_topic="/leader/state")
    cfg = micro_config()
    ds = PlayDataset.from_directory(data, cfg.data, cfg.image_size, cache_dir=tmp_path / "cache")
    np.testing.assert_allclose(ds.actions, joint_path(np.arange(len(ds.actions)) * 5, 0.0), atol=1e-6)


def test_clear_errors_for_missing_data(tmp_path):
    cfg = micro_config()
    with pytest.raises(DatasetError, match="no episodes"):
        list_episodes(tmp_path)
    with pytest.raises(DatasetError, match="does not exist"):
        list_episodes(tmp_path / "nowhere")
    other = dataclasses.replace(cfg.data, torque_topic="/nothing/here")
    write_play_episode(tmp_path / "a.mcap", seconds=1.0)
    with pytest.raises(DatasetError, match="/nothing/here"):
        PlayDataset.from_directory(tmp_path, other, cfg.image_size, cache_dir=tmp_path / "cache")
