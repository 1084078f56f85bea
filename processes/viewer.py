"""Viewer process: the operator's web page (hw_core/viewer), live from the rig's topics.

Serves http://<[viewer] host>:<port>/: the predicted frames, the rendered torque of each
joint with its clamp, the supervisor's mode and deadline misses, and the controls (episode
start / stop / success / fail / reset, feedback on / off, e-stop), which the page POSTs and
this process publishes as EpisodeEvents and OperatorCommands. With `[viewer] foxglove = true`
the same channels also go live to Foxglove.
"""

import queue
import sys
import time

from hw_core import topics
from hw_core.clock import mono_s
from hw_core.runtime import ProcessRuntime, process_args
from hw_core.viewer import EpisodeTracker, LiveChannels, ViewerServer, page_config
from hw_core.viewer.commands import describe
from hw_core.viewer.live import prediction_view, status_view, torque_view
from schemas import EpisodeEvent

LOOP_HZ = 50.0
TORQUE_VIEW_PERIOD_S = 0.04  # 25 Hz to the page: smooth plots, little CPU (haptics runs 200 Hz)


def main(argv=None) -> int:
    cfg, _ = process_args("viewer", argv)
    v = cfg.viewer
    with ProcessRuntime("viewer", cfg) as rt:
        live = LiveChannels()
        live.publish("config", page_config(cfg))
        episode = EpisodeTracker(recording=cfg.logger.autostart and "logger" in cfg.rig.processes)
        live.publish("episode", episode.view())
        outbox: queue.Queue = queue.Queue(maxsize=64)
        try:
            server = ViewerServer(v.host, v.port, live, outbox, token=v.token)
        except OSError as exc:
            rt.set_health("error", f"operator view: cannot listen on {v.host}:{v.port} "
                                   f"({exc.strerror or exc}); set [viewer] port")
            rt.heartbeat(force=True)
            time.sleep(0.5)  # let the heartbeat carry the reason to the supervisor
            return 2
        foxglove = None
        if v.foxglove:
            from hw_core.viewer.foxglove_live import FoxgloveLive

            foxglove = FoxgloveLive(v.host, v.foxglove_port)
            rt.log.info("Foxglove live: open %s in Foxglove (Open connection)", foxglove.url)
        server.start()
        print(f"operator view: {server.url}", flush=True)

        t = rt.transport
        predictions = t.subscriber(topics.WORLD_PREDICTION, keep_all=True)
        torques = t.subscriber(topics.LEADER_TORQUE_CMD, keep_all=False)
        statuses = t.subscriber(topics.SUPERVISOR_STATUS, keep_all=True)
        events = t.subscriber(topics.EPISODE_EVENT, keep_all=True)
        event_pub = t.publisher(topics.EPISODE_EVENT)
        command_pub = t.publisher(topics.OPERATOR_COMMAND)
        next_torque_view, unsent_torque = 0.0, None
        try:
            for cycle in rt.loop(LOOP_HZ):
                # The page's commands first: an e-stop must not wait behind frames.
                while True:
                    try:
                        msg = outbox.get_nowait()
                    except queue.Empty:
                        break
                    (event_pub if isinstance(msg, EpisodeEvent) else command_pub).put(msg)
                    rt.log.info("operator page: %s", describe(msg))
                new = predictions.drain()
                if new:
                    live.publish("prediction", prediction_view(new[-1]))  # the page shows the newest
                new_status = statuses.drain()
                if new_status:
                    live.publish("status", status_view(new_status[-1]))
                new_events = events.drain()
                for e in new_events:
                    episode.on_event(e)
                    live.publish("episode", episode.view())
                torque = torques.latest()
                unsent_torque = torque or unsent_torque
                if unsent_torque is not None and mono_s() >= next_torque_view:
                    next_torque_view = mono_s() + TORQUE_VIEW_PERIOD_S
                    live.publish("torque", torque_view(unsent_torque))
                    unsent_torque = None
                if foxglove is not None:
                    for p in new:
                        foxglove.send(topics.WORLD_PREDICTION.name, p)
                    for s in new_status:
                        foxglove.send(topics.SUPERVISOR_STATUS.name, s)
                    for e in new_events:
                        foxglove.send(topics.EPISODE_EVENT.name, e)
                    if torque is not None:
                        foxglove.send(topics.LEADER_TORQUE_CMD.name, torque)
        finally:
            server.close()
            if foxglove is not None:
                foxglove.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
