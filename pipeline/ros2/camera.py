"""Live RGB-D frames from ROS 2 camera topics over rmw_zenoh: the source of ``csa6d run ros2``.

The camera's publishers are found through their liveliness tokens and the topics chosen as
for a recording (:func:`recordings.streams.detect_streams`: the drivers' names, registered
depth, the colour camera's camera_info; ``--color/--depth/--camera-info`` pin them). Colour and
depth images (sensor_msgs Image or CompressedImage) are paired by header stamp within
``source.sync_tolerance_ms``; the newest pair is given out, older unpaired images are counted
as dropped. It offers what :class:`recordings.reader.Recording` offers the source stage:
``catalogue`` (None: the objects come from ``--objects``), ``frames()`` and ``stats``.

What does not fit is logged once per topic and kind and skipped, and the run goes on: a
publisher of another type or of another version of a type (its hash), a malformed token or
attachment, a sample that is not CDR of its type, an image that does not decode.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
import time
from typing import Iterator, Optional

import numpy as np

from recordings import decode as D
from recordings import ros2_msgs as M
from recordings.errors import BadMessageError, RecordingError
from recordings.frame import Frame
from recordings.mcap_io import ChannelInfo, FileScan
from recordings.reader import PairingStats, message_stamp_ns
from recordings.streams import StreamConfig, Streams, detect_streams

from ..config import PipelineConfig
from . import rmw
from .node import Node
from .typehash import type_hash

__all__ = ["Ros2Camera", "ROS2_INPUT", "SOURCE_NODE_SUFFIX", "discover_camera", "CameraTopics"]

log = logging.getLogger(__name__)

ROS2_INPUT = "ros2"            # the input name of ``csa6d run ros2``
SOURCE_NODE_SUFFIX = "_source"  # the camera's subscriber: node csa6d_source (the results' publisher is csa6d)
_TYPES = (M.IMAGE, M.COMPRESSED_IMAGE, M.CAMERA_INFO)


@dataclass(frozen=True)
class CameraTopics:
    """The chosen topics (``streams``: colour, depth, camera_info and why) and where they are."""
    streams: Streams
    where: str


def _where(node: Node) -> str:
    return f"ROS 2 domain {node.domain} (via {', '.join(node.cfg.connect) or 'no router'})"


def discover_camera(node: Node, config: StreamConfig, timeout_s: float) -> CameraTopics:
    """Wait up to ``timeout_s`` for colour, depth and camera_info publishers; the chosen topics,
    or a RecordingError naming what the graph has."""
    where = _where(node)
    hashes = {t: type_hash(t, M.MSGDEFS[t]) for t in _TYPES}
    deadline = time.monotonic() + timeout_s
    warned: set = set()
    last_error = None
    while True:
        eps = [e for e in node.graph(timeout_s=min(1.0, timeout_s)) if e.kind == "MP"]
        usable, ids = {}, 0
        for e in eps:
            try:
                ros_type = e.ros_type
            except ValueError:
                continue
            if ros_type not in _TYPES:
                continue
            if e.type_hash != hashes[ros_type]:
                if (e.topic, e.type_hash) not in warned:
                    warned.add((e.topic, e.type_hash))
                    log.warning("ros2: publisher of %s (%s) has type hash %s, expected %s: another version of the "
                                "message; skipped", e.topic, ros_type, e.type_hash, hashes[ros_type])
                continue
            ids += 1
            usable.setdefault(e.topic, ChannelInfo(ids, e.topic, "cdr", ros_type, "ros2msg"))
        scan = FileScan(path=where, channels=list(usable.values()), indexed=False, truncated=False)
        try:
            return CameraTopics(detect_streams(scan, config), where)
        except RecordingError as e:
            last_error = e
        if time.monotonic() > deadline:
            others = sorted({f"{e.topic} ({e.dds_type})" for e in eps if e.topic not in usable})
            raise RecordingError(f"{last_error} (waited {timeout_s:.0f} s, ros2.discovery_timeout_s"
                                 + (f"; other publishers: {', '.join(others)}" if others else "") + ")") from None
        time.sleep(0.2)


class Ros2Camera:
    """Frames from live ROS 2 camera topics (see the module doc)."""

    def __init__(self, cfg: PipelineConfig, end: Optional[threading.Event] = None):
        self.cfg = cfg
        self.end = end or threading.Event()
        r2, s = cfg.ros2, cfg.source
        self.config = s.stream_config()
        self.node = Node(r2, base_dir=cfg.base_dir, suffix=SOURCE_NODE_SUFFIX)
        try:
            self.topics = discover_camera(self.node, self.config, r2.discovery_timeout_s)
        except Exception:
            self.node.close()
            raise
        st = self.topics.streams
        self.streams = st
        self.path = self.topics.where
        self.catalogue = None
        self.stats = PairingStats()
        self.skipped: dict[str, int] = {}
        self._cv = threading.Condition()
        self._colors: list = []          # (stamp_ns, msg), in arrival order
        self._depths: list = []
        self._info = None
        qos = rmw.SENSOR_DATA_QOS if r2.camera_reliability == "best_effort" else rmw.QoS(depth=5)
        self.node.subscribe(st.color.topic, st.color.schema_name, lambda m, a: self._put(self._colors, m), qos)
        self.node.subscribe(st.depth.topic, st.depth.schema_name, lambda m, a: self._put(self._depths, m), qos)
        self.node.subscribe(st.camera_info.topic, st.camera_info.schema_name, self._put_info, qos)
        log.info("ros2: camera colour %s, depth %s, camera_info %s (%s)", st.color.topic, st.depth.topic,
                 st.camera_info.topic, st.why)

    # --- Zenoh callbacks -----------------------------------------------------------------
    def _put(self, queue: list, msg) -> None:
        stamp = message_stamp_ns(msg, time.time_ns())
        with self._cv:
            queue.append((stamp, msg))
            if len(queue) > self.cfg.ros2.max_queue:
                queue.pop(0)
                self._skip("queue_full" if queue is self._colors else "depth_queue_full")
            self._cv.notify_all()

    def _put_info(self, msg, att) -> None:
        with self._cv:
            self._info = msg
            self._cv.notify_all()

    def _skip(self, kind: str) -> None:
        self.skipped[kind] = self.skipped.get(kind, 0) + 1

    # --- pairing -------------------------------------------------------------------------
    def _take_pair(self):
        """The newest colour image with a depth image within the tolerance, and the depth; the
        images older than them are dropped (counted). None if there is none yet."""
        tol = int(self.config.sync_tolerance_ms * 1e6)
        best = None
        for ci in range(len(self._colors) - 1, -1, -1):
            cs = self._colors[ci][0]
            near = [(abs(ds - cs), di) for di, (ds, _) in enumerate(self._depths) if abs(ds - cs) <= tol]
            if near:
                best = (ci, min(near)[1])
                break
        if best is None:
            return None
        ci, di = best
        color, depth = self._colors[ci], self._depths[di]
        self.stats.unpaired_color += ci
        self.stats.unpaired_depth += di
        del self._colors[:ci + 1]
        del self._depths[:di + 1]
        return color, depth

    def frames(self, start: int = 0, stop: Optional[int] = None) -> Iterator[Frame]:
        """Frames until ``stop`` frames were given, ``ros2.duration_s`` passed since the first,
        or the end event is set (Ctrl-C: the stream ends, and the run finishes what it has)."""
        duration = self.cfg.ros2.duration_s
        t_first = None
        index = 0
        last_stamp = -1
        with self._cv:          # images that came before the stream started are stale: the first frame is the next
            self._colors.clear()
            self._depths.clear()
        first_deadline = time.monotonic() + self.cfg.ros2.discovery_timeout_s
        try:
            while not self.end.is_set():
                if stop is not None and index >= stop:
                    return
                if t_first is not None and duration and time.monotonic() - t_first >= duration:
                    return
                with self._cv:
                    pair = self._take_pair() if self._info is not None else None
                    if pair is None:
                        self._cv.wait(0.1)
                        if t_first is None and time.monotonic() > first_deadline:
                            what = "camera_info" if self._info is None else "a colour image with a depth image"
                            raise RecordingError(f"{self.path}: no {what} within {self.cfg.ros2.discovery_timeout_s:.0f} s "
                                                 f"on {self.streams.color.topic}, {self.streams.depth.topic}, "
                                                 f"{self.streams.camera_info.topic} (ros2.discovery_timeout_s)")
                        continue
                    info = self._info
                (stamp, cmsg), (_, dmsg) = pair
                if stamp <= last_stamp:          # a stamp given out already, or older: not a new frame
                    self.stats.out_of_order += 1
                    continue
                last_stamp = stamp
                try:
                    frame = self._frame(index, stamp, cmsg, dmsg, info)
                except BadMessageError as e:
                    self.stats.bad_frames += 1
                    if self.stats.bad_frames == 1:
                        log.warning("ros2: %s (further bad images are counted)", e)
                    continue
                if t_first is None:
                    t_first = time.monotonic()
                index += 1
                self.stats.frames += 1
                yield frame
        finally:
            self.close()

    def _frame(self, index: int, stamp: int, cmsg, dmsg, info) -> Frame:
        st = self.streams
        K, _, _ = D.camera_matrix(info, f"ROS 2 topic {st.camera_info.topic}")
        rgb = (D.decode_compressed_color if st.color_compressed else D.decode_color)(cmsg, f"ROS 2 topic {st.color.topic}")
        depth = (D.decode_compressed_depth if st.depth_compressed else D.decode_depth)(dmsg, f"ROS 2 topic {st.depth.topic}")
        if depth.shape != rgb.shape[:2]:
            raise RecordingError(f"{self.path}: depth {st.depth.topic} is {depth.shape[1]}x{depth.shape[0]} but colour "
                                 f"{st.color.topic} is {rgb.shape[1]}x{rgb.shape[0]}: depth must be registered to the "
                                 "colour camera (the driver's aligned depth topic, --depth TOPIC)")
        h = D.field(cmsg, "header")
        fid = str(D.field(h, "frame_id") or "camera") if h is not None else "camera"
        return Frame(index=index, stamp_ns=stamp, rgb=rgb, depth=np.asarray(depth, np.float32), K=K, frame_id=fid)

    def summary(self) -> dict:
        skipped = {**self.skipped, "unpaired_color": self.stats.unpaired_color,
                   "out_of_order": self.stats.out_of_order, "bad_image": self.stats.bad_frames}
        skipped.update({f"{t}: {k}": v for t, per in self.node.problems.counts.items() for k, v in per.items()})
        return {"frames": self.stats.frames, "color": self.streams.color.topic, "depth": self.streams.depth.topic,
                "camera_info": self.streams.camera_info.topic, "skipped": {k: v for k, v in skipped.items() if v}}

    def close(self) -> None:
        if getattr(self, "_closed", False):
            return
        self._closed = True
        self.node.close()
