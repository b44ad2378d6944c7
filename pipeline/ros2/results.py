"""The run's results as ROS 2 topics (``ros2.publish``): the sink hands over each frame's
messages as it writes them to the output, and they go out in rmw_zenoh's format --
estimates and tracks as vision_msgs/msg/Detection3DArray, camera -> object frames on /tf."""
from __future__ import annotations

import logging
import time

from recordings import ros2_msgs as M

from ..config import Ros2Config
from .node import Node

__all__ = ["ResultPublisher"]

log = logging.getLogger(__name__)


class ResultPublisher:
    def __init__(self, cfg: Ros2Config, base_dir: str = ""):
        self.node = Node(cfg, base_dir=base_dir)
        self.estimates = self.node.publisher(cfg.estimates_topic, M.DETECTION3D_ARRAY)
        self.tracks = self.node.publisher(cfg.tracks_topic, M.DETECTION3D_ARRAY)
        self.tf = self.node.publisher(cfg.tf_topic, M.TF_MESSAGE)
        self.messages = 0
        self.errors = 0
        self.ms: list[float] = []
        log.info("ros2: node %s%s on domain %d publishes %s, %s and %s", self.node.namespace.rstrip("/") + "/",
                 self.node.name, self.node.domain, self.estimates.topic, self.tracks.topic, self.tf.topic)

    def publish(self, estimates: dict, tracks: dict, tf: dict | None) -> None:
        """One frame's messages (dicts as written to the output)."""
        t0 = time.perf_counter()
        try:
            self.estimates.publish(estimates)
            self.tracks.publish(tracks)
            self.messages += 2
            if tf is not None:
                self.tf.publish(tf)
                self.messages += 1
        except Exception as e:          # a ROS 2 problem never costs the run its output
            self.errors += 1
            if self.errors == 1:
                log.warning("ros2: publishing failed: %s (further errors are counted)", e)
        self.ms.append((time.perf_counter() - t0) * 1e3)

    def summary(self) -> dict:
        import numpy as np
        a = np.asarray(self.ms, float)
        return {"node": self.node.name, "domain": self.node.domain, "messages": self.messages, "errors": self.errors,
                "topics": [self.estimates.topic, self.tracks.topic, self.tf.topic],
                **({"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95))} if a.size else {})}

    def close(self) -> None:
        self.node.close()
