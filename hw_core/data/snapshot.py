"""A still picture of an episode in the shipped Foxglove layout's arrangement (matplotlib, Agg).

    hapticworld mcap snapshot EPISODE [--at SECONDS] [-o PNG]

Everything is drawn from what the episode recorded, as Foxglove would read it:
- the 3D view: both arms at the chosen time, from the last /leader/transforms and
  /follower/transforms at or before it, chained from `world` (each URDF joint of the recorded
  /robot_description drawn as a segment from parent link to child link, each arm joint as a dot);
- the predicted frame (/world/prediction/frame) and the camera (/camera/head/image) at that time;
- per joint, the torque plots of the layout: measured (/follower/state.tau), predicted
  (/world/prediction.tau_hat), rendered feedback (/leader/torque_cmd.tau) and what the leader
  put on the wire (/leader/state.tau_cmd), against ± the clamp (/safety/torque_clamp), with the
  chosen time marked.

It is not Foxglove: no Foxglove build runs here. A topic the episode lacks leaves its panel
empty and says so.
"""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np

from hw_core.camera import decode_image
from hw_core.data.arm_scene import (
    ARM_ROLES, ROBOT_DESCRIPTION_TOPIC, WORLD_FRAME, chain_transforms, frame_prefix, parse_urdf_tree,
    transforms_topic,
)
from hw_core.data.episode_extras import CLAMP_TOPIC
from hw_core.data.episode_reader import Episode
from hw_core.robot.description import JOINT_NAMES

ARM_COLOURS = {"leader": "#1f77b4", "follower": "#ff7f0e"}
SERIES = (  # topic, field, label, colour: the layout's plot series
    ("/follower/state", "tau", "measured (follower)", "#1f77b4"),
    ("/world/prediction", "tau_hat", "predicted", "#ff7f0e"),
    ("/leader/torque_cmd", "tau", "rendered feedback", "#2ca02c"),
    ("/leader/state", "tau_cmd", "leader wire", "#d62728"),
)
IMAGES = (("/world/prediction/frame", "predicted frame"), ("/camera/head/image", "camera"))


def _last_at(episode: Episode, topic: str, t_ns: int):
    """The body of the last message on `topic` logged at or before t_ns (None if none)."""
    if topic not in episode.topics():
        return None
    last = None
    for log_ns, body in episode.messages(topic):
        if log_ns > t_ns:
            break
        last = body
    return last


def _series(episode: Episode, topic: str, field: str) -> tuple[np.ndarray, np.ndarray]:
    if topic not in episode.topics():
        return np.zeros(0), np.zeros((0, len(JOINT_NAMES)))
    nan = [float("nan")] * len(JOINT_NAMES)
    # A vision-only model's predictions carry no torque (their zeros are placeholders): a gap.
    rows = [(t, body[field] if body.get("torque_predicted", True) else nan) for t, body in episode.messages(topic)]
    t = (np.array([r[0] for r in rows], dtype=np.int64) - episode.start_ns) / 1e9
    return t, np.array([r[1] for r in rows], dtype=float)


def _draw_arms(ax, episode: Episode, t_ns: int) -> None:
    description = _last_at(episode, ROBOT_DESCRIPTION_TOPIC, t_ns)
    if description is None:
        ax.set_title("no /robot_description in this episode")
        return
    tree = parse_urdf_tree(description["data"])
    drawn = []
    for role in ARM_ROLES:
        message = _last_at(episode, transforms_topic(role), t_ns)
        if message is None:
            continue
        poses = chain_transforms(message["transforms"], WORLD_FRAME)
        prefix, colour = frame_prefix(role), ARM_COLOURS[role]
        for joint in tree.joints:
            a, b = poses[prefix + joint.parent][:3, 3], poses[prefix + joint.child][:3, 3]
            ax.plot(*zip(a, b), color=colour, linewidth=3 if joint.parent != tree.root else 5,
                    solid_capstyle="round")
            if joint.kind == "revolute":
                ax.scatter(*b, color=colour, s=40, edgecolors="black", linewidths=0.5, depthshade=False)
        drawn.append(role)
    ax.set_title("3D: " + ", ".join(f"{r} ({'blue' if r == 'leader' else 'orange'})" for r in drawn))
    ax.set_xlim(-0.6, 0.6), ax.set_ylim(-1.1, 1.1), ax.set_zlim(0.0, 1.3)
    ax.set_box_aspect((1.2, 2.2, 1.3))
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.view_init(elev=12, azim=-25)
    ax.set_proj_type("ortho")  # both arms the same size: they are the same arm


def _draw_image(ax, episode: Episode, topic: str, title: str, t_ns: int) -> None:
    ax.set_xticks([]), ax.set_yticks([])
    body = _last_at(episode, topic, t_ns)
    if body is None:
        ax.set_title(f"{title}: not in this episode", fontsize=9)
        return
    image = decode_image(base64.b64decode(body["data"]))  # BGR
    ax.imshow(image[:, :, ::-1])
    ax.set_title(f"{title} {topic}", fontsize=9)


def render_snapshot(episode: Episode, out: Path | str, at_s: float | None = None) -> Path:
    """Draw `episode` at `at_s` seconds from its start (default: the middle) into the PNG `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    duration_s = (episode.end_ns - episode.start_ns) / 1e9
    at_s = duration_s / 2 if at_s is None else float(at_s)
    if not 0.0 <= at_s <= duration_s:
        raise ValueError(f"--at {at_s} s is outside the episode (0 … {duration_s:.1f} s)")
    t_ns = episode.start_ns + int(at_s * 1e9)

    fig = plt.figure(figsize=(18, 10), dpi=100)
    grid = fig.add_gridspec(4, 4, width_ratios=[1.3, 0.7, 1, 1], wspace=0.25, hspace=0.45)
    _draw_arms(fig.add_subplot(grid[0:3, 0:2], projection="3d"), episode, t_ns)
    for k, (topic, title) in enumerate(IMAGES):
        _draw_image(fig.add_subplot(grid[3, k]), episode, topic, title, t_ns)

    series = [(label, colour, *_series(episode, topic, field)) for topic, field, label, colour in SERIES]
    clamp_t, clamp_upper = _series(episode, CLAMP_TOPIC, "upper_nm")
    for j, name in enumerate(JOINT_NAMES):
        ax = fig.add_subplot(grid[j // 2, 2 + j % 2])
        for label, colour, t, values in series:
            if len(t):
                ax.plot(t, values[:, j], color=colour, linewidth=1, label=label)
        if len(clamp_t):
            ax.plot(clamp_t, clamp_upper[:, j], color="#7f7f7f", linestyle="--", linewidth=1, label="clamp ±")
            ax.plot(clamp_t, -clamp_upper[:, j], color="#7f7f7f", linestyle="--", linewidth=1)
        ax.axvline(at_s, color="black", linewidth=0.8)
        ax.set_title(f"{name} torque [N·m]", fontsize=9)
        ax.tick_params(labelsize=7)
        if j == 0:
            ax.legend(fontsize=6, loc="upper left", ncol=2)
    task = episode.metadata.get("task", "?")
    fig.suptitle(f"episode {episode.metadata.get('episode', '')} (task {task}) at {at_s:.1f} s of "
                 f"{duration_s:.1f} s: the layout's panels drawn with matplotlib from the recorded topics",
                 fontsize=11)
    out = Path(out)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
