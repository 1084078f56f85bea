"""Episodes on disk: MCAP files written by the logger, read back, repaired; datasets.

Only this package (and the dataset code) imports `mcap`; everything else goes through it.
"""

from hw_core.data.episode_reader import Episode, EpisodeReadError, TopicInfo, read_episode
from hw_core.data.episode_writer import METADATA_NAME, EpisodeWriteError, EpisodeWriter, mcap_topic
from hw_core.data.recover import RecoverReport, recover

__all__ = [
    "Episode", "EpisodeReadError", "EpisodeWriteError", "EpisodeWriter", "METADATA_NAME",
    "RecoverReport", "TopicInfo", "mcap_topic", "read_episode", "recover",
]
