"""The paired depth dataset: HDF5 schema, shard writer, manifest, torch reader and tools.

``PairedDepthDataset`` is imported on first use so that collection workers, which only write
shards, do not pay for importing torch.
"""

from crl.data.check import CheckReport, check
from crl.data.episodes import UAVEpisode, iterate_episodes
from crl.data.info import DatasetInfo, info
from crl.data.manifest import open_dataset
from crl.data.pack import pack
from crl.data.schema import FORMAT_NAME, FORMAT_VERSION
from crl.data.view import view

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "CheckReport", "DatasetInfo", "PairedDepthDataset", "UAVEpisode",
           "check", "info", "iterate_episodes", "open_dataset", "pack", "view"]


def __getattr__(name: str):
    if name == "PairedDepthDataset":
        from crl.data.reader import PairedDepthDataset

        return PairedDepthDataset
    raise AttributeError(f"module 'crl.data' has no attribute {name!r}")
