"""The operator view: a local web page showing the rig live, with the episode and safety
controls (served by processes/viewer.py).

- `live`: the page's channels (predicted frame, rendered torque, supervisor status, episode)
  as JSON-ready dicts, and the newest value of each for the page's clients;
- `commands`: what the page may POST, validated into EpisodeEvents and OperatorCommands;
- `server`: the HTTP server (standard library only; Server-Sent Events for the live data);
- `foxglove_live`: the same channels live to Foxglove (optional, `[viewer] foxglove = true`);
- `static/`: the page itself (index.html, app.js), no build step.
"""

from hw_core.viewer.commands import COMMANDS, CommandError, parse_command
from hw_core.viewer.live import EpisodeTracker, LiveChannels, page_config
from hw_core.viewer.server import ViewerServer, viewer_url

__all__ = [
    "COMMANDS", "CommandError", "EpisodeTracker", "LiveChannels", "ViewerServer", "page_config",
    "parse_command", "viewer_url",
]
