"""Training data for CSA6D: frame sources behind one interface and per-object samples.

* :mod:`csa6d.datasets.sources` — :class:`SynthSource` (rendered on the fly),
  :class:`McapSource` (recordings / pre-rendered shards with ground truth),
  :class:`YcbvSource` (YCB-Video official layout), :class:`BopSource` (BOP scenes).
* :mod:`csa6d.datasets.objects` — :class:`ObjectDataset` (the :class:`PoseDataset`
  protocol): augmented :class:`TrainSample` per visible object.
* :mod:`csa6d.datasets.shards` — pre-rendering synthetic scenes to MCAP shards.

Nothing here imports torch.
"""
from .objects import Instance, ObjectDataset, PoseDataset, TrainSample, merge_catalogues
from .shards import render_shards, scene_options, shard_path
from .sources import BopSource, DatasetError, McapSource, SynthSource, YcbvSource, build_source, expand_mcap_paths

__all__ = ["TrainSample", "PoseDataset", "ObjectDataset", "Instance", "merge_catalogues", "SynthSource",
           "McapSource", "YcbvSource", "BopSource", "build_source", "expand_mcap_paths", "DatasetError",
           "render_shards", "scene_options", "shard_path"]
