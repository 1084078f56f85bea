"""Logger process: every topic of the rig → one MCAP file per episode.

Lossless input (a FIFO subscriber on `hw/<rig>/**`; LOSSLESS topics are published with
congestion BLOCK), chunks flushed at least every second, episode boundaries from
`episode/event`. A write error (disk full, unwritable path) is reported as an error in the
heartbeat, which puts the supervisor in SAFE; what was already flushed stays on disk.
Each episode also carries, for Foxglove, the robot description, both arms' frame transforms
(forward kinematics here, out of the arms' real-time loops) and the torque clamp
(hw_core/data/episode_extras.py).
"""

import json
import sys
import time

from hw_core import topics
from hw_core.clock import stamp_ns
from hw_core.data.arm_scene import ArmScene
from hw_core.data.episode_extras import EpisodeExtras
from hw_core.data.episode_writer import EpisodeWriteError, EpisodeWriter
from hw_core.data.scene_start import rig_instruction
from hw_core.runtime import ProcessRuntime, process_args
from hw_core.version import software_version
from schemas import EpisodeEvent
from schemas.logform import log_records


def episode_metadata(cfg, episode_id: str, told: str | None = None) -> dict[str, str]:
    """The episode's metadata; `told`: the rig's instruction, if already read (it reads the
    context episode: once per logger, not once per episode)."""
    inference = cfg.inference
    if "inference" not in cfg.rig.processes:
        model_id = "none"  # phase 1: a recording of the world itself
    elif inference.predictor == "replay":
        model_id = f"replay:{inference.replay.episode}"
    else:
        model_id = inference.predictor
    if told is None:
        told = logged_instruction(cfg)
    return {
        "task": cfg.task.name,
        "instruction": told,
        "episode": episode_id,
        "config": json.dumps({k: v for k, v in cfg.to_dict().items() if k != "source_path"}),
        "model_id": model_id,
        "predictor": inference.predictor if "inference" in cfg.rig.processes else "none",
        "software_version": software_version(),
        "started_ns": str(stamp_ns()),
    }


def logged_instruction(cfg) -> str:
    try:
        return rig_instruction(cfg)
    except Exception:  # noqa: BLE001 — metadata: nothing about it may stop a recording
        return cfg.task.instruction   # as configured, though its scene asks otherwise (the policy process refuses it)


def main(argv=None) -> int:
    cfg, args = process_args("logger", argv)
    out_dir = cfg.resolve(cfg.logger.episodes_dir) if cfg.logger.episodes_dir else args.run_dir
    with ProcessRuntime("logger", cfg) as rt:
        inbox = rt.transport.raw_subscriber("**")
        scene = ArmScene(cfg.robot.mount)
        told = logged_instruction(cfg)          # what every episode of this rig is told
        writer: EpisodeWriter | None = None
        extras: EpisodeExtras | None = None  # the open episode's
        count = 0

        def open_episode(name: str = "") -> EpisodeWriter | None:
            nonlocal count, extras
            count += 1
            episode_id = name or f"{cfg.task.name}_{time.strftime('%Y%m%d-%H%M%S')}_{count:03d}"
            path = out_dir / f"{episode_id}.mcap"
            try:
                out_dir.mkdir(parents=True, exist_ok=True)
                w = EpisodeWriter(path, episode_metadata(cfg, episode_id, told),
                                  flush_interval_s=cfg.logger.flush_interval_s)
            except EpisodeWriteError as exc:
                rt.set_health("error", f"cannot write episodes: {exc.short}")
                return None
            except OSError as exc:
                rt.set_health("error", f"cannot write episodes to {out_dir}: {exc.strerror}")
                return None
            extras = EpisodeExtras(scene, cfg.safety.torque_clamp_nm)
            try:
                write_all(w, extras.at_start(stamp_ns()))
            except EpisodeWriteError as exc:
                rt.set_health("error", exc.short)
                w.close()  # after a write error this only closes the file
                return None
            rt.log.info("episode %s → %s", episode_id, path)
            return w

        def write_all(w: EpisodeWriter, records, publish_time_ns: int | None = None) -> None:
            now = stamp_ns()
            for record in records:
                w.write(record, log_time_ns=now,
                        publish_time_ns=now if publish_time_ns is None else publish_time_ns)

        def close_episode(w: EpisodeWriter | None) -> None:
            if w is None:
                return
            try:
                write_all(w, extras.at_end(stamp_ns()))
            except EpisodeWriteError as exc:
                rt.set_health("error", exc.short)
            try:
                w.close()
            except EpisodeWriteError as exc:
                rt.set_health("error", exc.short)

        if cfg.logger.autostart:
            writer = open_episode()
        for cycle in rt.loop(50.0):
            for name, msg in inbox.drain():
                # Working through a backlog (the cores were busy elsewhere) is progress, not a
                # hang: beat on the way (rate-limited), or the supervisor sees a hung logger.
                rt.heartbeat()
                if isinstance(msg, EpisodeEvent):
                    if msg.kind == "start":
                        close_episode(writer)
                        writer = open_episode(msg.episode)
                if writer is None:
                    continue
                try:
                    write_all(writer, log_records(f"/{name}", msg) + extras.for_message(msg),
                              publish_time_ns=msg.header.stamp_ns)
                except EpisodeWriteError as exc:
                    rt.set_health("error", exc.short)
                    writer = None
                    continue
                if isinstance(msg, EpisodeEvent) and msg.kind == "stop":
                    close_episode(writer)
                    writer = None
            if writer is not None:
                try:
                    write_all(writer, extras.due(stamp_ns()))
                    writer.maybe_flush()
                except EpisodeWriteError as exc:
                    rt.set_health("error", exc.short)
                    writer = None
        close_episode(writer)
    return 0


if __name__ == "__main__":
    sys.exit(main())
