"""Source stage: reads the input MCAP (or, for the input ``ros2``, live ROS 2 camera topics:
:mod:`pipeline.ros2.camera`) and emits frame packets, then an end-of-stream packet."""
from __future__ import annotations

import threading
from typing import Iterator, Optional

from recordings.reader import open_recording

from ..config import PipelineConfig
from ..packets import frame_to_packet
from ..wire import Packet

__all__ = ["SourceStage"]


class SourceStage:
    name = "source"

    def __init__(self, cfg: PipelineConfig, input_path: str, end: Optional[threading.Event] = None):
        """``end``: set to end a live feed's stream (``csa6d run ros2``: Ctrl-C)."""
        s = cfg.source
        self.cfg = s
        from ..ros2.camera import ROS2_INPUT
        if input_path == ROS2_INPUT:
            from ..ros2.camera import Ros2Camera
            self.recording = Ros2Camera(cfg, end)
        else:
            self.recording = open_recording(input_path, s.stream_config())
        self.catalogue = self.recording.catalogue
        if s.objects:              # a recording without a catalogue (or one overridden): a model set's objects
            from ..model_choice import objects_catalogue
            self.catalogue, _ = objects_catalogue(s.objects, cfg.base_dir)
        self.count = 0

    def packets(self) -> Iterator[Packet]:
        stop = self.cfg.max_frames or None
        for frame in self.recording.frames(stop=stop):
            self.count += 1
            yield frame_to_packet(frame)
        st = self.recording.stats
        meta = {"frames": self.count, "unpaired_color": st.unpaired_color, "unpaired_depth": st.unpaired_depth,
                "truncated": st.truncated, "input_dropped": st.dropped}
        if hasattr(self.recording, "summary"):         # a live ROS 2 feed: its topics and what it skipped
            meta["ros2_camera"] = self.recording.summary()
        yield Packet("eos", self.count, meta=meta)
