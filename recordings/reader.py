"""Reading synchronised RGB-D frames from any supported MCAP recording, streaming.

    with open_recording("scene.mcap") as rec:
        for frame in rec.frames():
            ...

Memory stays bounded whatever the file length: messages are decoded as they stream and
at most ``StreamConfig.max_pending`` images wait for a partner.
"""
from __future__ import annotations

import bisect
import logging
import os
from dataclasses import dataclass
from typing import Iterator, Optional

import numpy as np

from . import decode as D
from .catalogue import METADATA_NAME, Catalogue
from .errors import BadMessageError, MissingCameraInfoError, RecordingError
from .frame import Frame, GroundTruth, ObjectPose
from .mcap_io import Decoders, FileScan, ReadStats, iter_raw, scan_file
from .ros2_msgs import pose_to_T, stamp_to_ns
from .streams import StreamConfig, Streams, detect_streams

__all__ = ["Recording", "open_recording", "PairingStats", "message_stamp_ns"]

log = logging.getLogger(__name__)


@dataclass
class PairingStats:
    """What reading cost: frames read, images without a partner, colour images older than a
    frame already given out (``out_of_order``: log order beyond the reorder window), messages
    and frames that could not be decoded (``bad_messages``: the message itself; ``bad_frames``: its image
    payload), whether the file was cut short."""
    frames: int = 0
    unpaired_color: int = 0
    unpaired_depth: int = 0
    messages: int = 0
    truncated: bool = False
    error: str = ""
    bad_messages: int = 0
    bad_frames: int = 0
    out_of_order: int = 0
    damaged_chunks: list = None          # mcap_io.DamagedChunk of chunks failing their CRC
    damaged_frames: int = 0              # colour images lost in them
    upsampled_depth: bool = False

    @property
    def dropped(self) -> dict:
        """Input frames lost, by reason."""
        return {"unpaired_color": self.unpaired_color, "out_of_order": self.out_of_order,
                "bad_message": self.bad_messages, "bad_image": self.bad_frames, "damaged_chunk": self.damaged_frames}

_MAX_WARNINGS = 5      # per kind; later ones are counted, not printed


def message_stamp_ns(msg, log_time: int) -> int:
    """Capture stamp of a decoded message: ROS header.stamp, Foxglove timestamp, else log time."""
    h = D.field(msg, "header")
    if h is not None:
        st = D.field(h, "stamp")
        if st is not None:
            return stamp_to_ns(st)
    ts = D.field(msg, "timestamp")
    if ts is not None:
        if isinstance(ts, dict):
            return int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", ts.get("nanosec", 0)))
        return int(getattr(ts, "seconds", 0)) * 1_000_000_000 + int(getattr(ts, "nanos", 0))
    return int(log_time)


def _frame_id(msg) -> str:
    h = D.field(msg, "header")
    fid = D.field(h, "frame_id") if h is not None else D.field(msg, "frame_id")
    return str(fid or "camera")


class Recording:
    """An RGB-D recording on disk: its streams, catalogue, and a frame iterator."""

    def __init__(self, path: str | os.PathLike, config: StreamConfig = StreamConfig(),
                 scan: Optional[FileScan] = None):
        self.path = os.fspath(path)
        self.config = config
        self.scan = scan if scan is not None else scan_file(self.path)
        self.streams: Streams = detect_streams(self.scan, config)
        self.catalogue: Optional[Catalogue] = None
        if METADATA_NAME in self.scan.metadata:
            self.catalogue = Catalogue.from_metadata(self.scan.metadata[METADATA_NAME], self.scan.attachments)
        self.stats = PairingStats()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc) -> None:
        pass

    @property
    def has_ground_truth(self) -> bool:
        return self.streams.gt_objects is not None

    # --- decoding -------------------------------------------------------------------------
    def decode_color(self, msg) -> np.ndarray:
        """A decoded message of the colour topic -> (H, W, 3) uint8 RGB."""
        where = f"{self.path}: topic {self.streams.color.topic}"
        return D.decode_compressed_color(msg, where) if self.streams.color_compressed else D.decode_color(msg, where)

    def decode_depth(self, msg) -> np.ndarray:
        """A decoded message of the depth topic -> (H, W) float32 metres."""
        where = f"{self.path}: topic {self.streams.depth.topic}"
        return D.decode_compressed_depth(msg, where) if self.streams.depth_compressed else D.decode_depth(msg, where)

    # --- iteration --------------------------------------------------------------------------
    def frames(self, start: int = 0, stop: Optional[int] = None) -> Iterator[Frame]:
        """Synchronised frames with index in [start, stop)."""
        st = self.streams
        tol = int(self.config.sync_tolerance_ms * 1e6)
        cap = self.config.max_pending
        stats = self.stats = PairingStats()
        raw_stats = ReadStats()
        dec = Decoders()
        colors: list = []          # (stamp, arrival, msg), kept sorted by header stamp
        depths: list = []
        K: Optional[tuple] = None
        gt_objs: dict[int, list] = {}
        gt_label: dict[int, np.ndarray] = {}
        gt_cam: dict[int, np.ndarray] = {}
        last_depth_stamp = -1
        last_emitted = -1          # stamp of the last colour image paired or given up
        window = int(self.config.reorder_window_s * 1e9)
        arrival = 0
        n_color = 0
        index = 0

        def lookup(d: dict, stamp: int):
            if stamp in d:
                return d[stamp]
            if not d:
                return None
            k = min(d, key=lambda s: abs(s - stamp))
            return d[k] if abs(k - stamp) <= tol else None

        def emit(final: bool):
            nonlocal index, last_emitted
            while colors:
                tc, _, cmsg = colors[0]
                ready = final or last_depth_stamp > tc + tol + window or len(colors) > cap
                if not ready or (K is None and not final):
                    return
                if K is None:
                    raise MissingCameraInfoError(f"{self.path}: no message on camera info topic "
                                                 f"{st.camera_info.topic} decoded before the end of the file")
                colors.pop(0)
                last_emitted = max(last_emitted, tc)
                best = None
                if depths:
                    j = int(np.argmin([abs(d[0] - tc) for d in depths]))
                    if abs(depths[j][0] - tc) <= tol:
                        best = j
                if best is None:
                    stats.unpaired_color += 1
                    while depths and depths[0][0] < tc - tol:
                        depths.pop(0)
                        stats.unpaired_depth += 1
                    continue
                for _ in range(best):
                    depths.pop(0)
                    stats.unpaired_depth += 1
                dmsg = depths.pop(0)[2]
                if index >= start and (stop is None or index < stop):
                    try:
                        frame = self._make_frame(index, tc, cmsg, dmsg, K, lookup(gt_objs, tc), lookup(gt_label, tc),
                                                 lookup(gt_cam, tc))
                    except BadMessageError as e:
                        stats.bad_frames += 1
                        self._bad(stats.bad_frames, f"{e} (stamp {tc} ns); frame skipped")
                        self._check_bad(stats)
                        continue
                    yield frame
                index += 1
                stats.frames = index
                for d in (gt_objs, gt_label, gt_cam):
                    for s in [s for s in d if s < tc - tol]:
                        del d[s]

        topics = st.topics
        for schema, channel, message in iter_raw(self.path, topics, self.scan.indexed, raw_stats):
            if stop is not None and index >= stop:
                break
            topic = channel.topic
            try:
                msg = dec.decode(schema, channel, message)
            except Exception as e:     # any decoder failure of one payload: that message is lost, not the file
                stats.bad_messages += 1
                self._bad(stats.bad_messages, f"{self.path}: topic {topic}, log time {message.log_time} ns: "
                                              f"message cannot be decoded ({type(e).__name__}: {e}); skipped")
                self._check_bad(stats)
                continue
            stamp = message_stamp_ns(msg, message.log_time)
            arrival += 1
            if topic == st.color.topic:
                n_color += 1
                if stamp <= last_emitted:          # older than a frame already given out: beyond the window
                    stats.out_of_order += 1
                    self._bad(stats.out_of_order, f"{self.path}: topic {topic}: stamp {stamp} ns arrives after "
                                                  f"{last_emitted} ns was paired (log order differs from stamp order "
                                                  f"by more than source.reorder_window_s = "
                                                  f"{self.config.reorder_window_s} s); frame dropped")
                else:
                    bisect.insort(colors, (stamp, arrival, msg), key=lambda c: (c[0], c[1]))
            elif topic == st.depth.topic:
                bisect.insort(depths, (stamp, arrival, msg), key=lambda c: (c[0], c[1]))
                last_depth_stamp = max(last_depth_stamp, stamp)
                if len(depths) > cap and not colors:
                    depths.pop(0)
                    stats.unpaired_depth += 1
            elif topic == st.camera_info.topic:
                try:
                    K = D.camera_matrix(msg, f"{self.path}: topic {topic}")
                except BadMessageError as e:          # the previous intrinsics stay; none yet: frames wait
                    stats.bad_messages += 1
                    self._bad(stats.bad_messages, f"{e}; skipped")
            elif st.gt_objects is not None and topic == st.gt_objects.topic:
                gt_objs[stamp] = [ObjectPose(d.results[0].hypothesis.class_id, pose_to_T(d.results[0].pose.pose),
                                             d.id) for d in msg.detections if d.results]
            elif st.gt_label is not None and topic == st.gt_label.topic:
                gt_label[stamp] = D.decode_label(msg, f"{self.path}: topic {topic}")
            elif st.gt_camera_pose is not None and topic == st.gt_camera_pose.topic:
                gt_cam[stamp] = pose_to_T(msg.pose)
            yield from emit(False)
        if stop is None or index < stop:
            yield from emit(True)
        stats.unpaired_color += len(colors)
        stats.unpaired_depth += len(depths)
        stats.messages, stats.truncated, stats.error = raw_stats.messages, raw_stats.truncated or self.scan.truncated, raw_stats.error
        stats.damaged_chunks = list(raw_stats.damaged)
        if stats.damaged_chunks:
            expected = self.streams.color.message_count
            stats.damaged_frames = max(0, expected - n_color) if expected and stop is None and start == 0 \
                else len(stats.damaged_chunks)
            for d in stats.damaged_chunks:
                log.warning("%s: damaged %s; its messages were skipped", self.path, d.describe())
            log.warning("%s: %d damaged chunk(s) cost %d colour frames", self.path, len(stats.damaged_chunks),
                        stats.damaged_frames)
        if stats.truncated:
            log.warning("%s: file is truncated or damaged (%s); read %d frames from %d messages before the cut",
                        self.path, stats.error or self.scan.error, stats.frames, stats.messages)
        if stats.bad_messages + stats.bad_frames:
            log.warning("%s: %d messages and %d images could not be decoded; their frames were skipped", self.path,
                        stats.bad_messages, stats.bad_frames)
        if stats.frames == 0 and stats.bad_messages + stats.bad_frames:
            raise RecordingError(f"{self.path}: no frame could be read: {stats.bad_messages} messages and "
                                 f"{stats.bad_frames} images could not be decoded")
        lost = sum(stats.dropped.values())
        if lost > 0.01 * max(1, stats.frames + lost):
            log.warning("%s: %d of %d input frames dropped (%s)", self.path, lost, stats.frames + lost,
                        ", ".join(f"{k} {v}" for k, v in stats.dropped.items() if v))
        if stats.unpaired_color or stats.unpaired_depth:
            log.warning("%s: %d colour and %d depth images had no partner within %.1f ms", self.path,
                        stats.unpaired_color, stats.unpaired_depth, self.config.sync_tolerance_ms)

    def _upsample_depth(self, depth: np.ndarray, shape: tuple) -> np.ndarray:
        """Depth at 1/k of the colour size (same field of view) -> nearest upsampling into the
        colour camera, with one warning; other sizes are left to the caller's refusal."""
        k = _integer_factor(depth.shape, shape)
        if not k:
            return depth
        if not self.stats.upsampled_depth:
            self.stats.upsampled_depth = True
            log.warning("%s: depth %s is %dx%d, 1/%d of colour %s (%dx%d): upsampled (nearest) into the colour camera",
                        self.path, self.streams.depth.topic, depth.shape[1], depth.shape[0], k,
                        self.streams.color.topic, shape[1], shape[0])
        return np.repeat(np.repeat(depth, k, axis=0), k, axis=1)

    def _bad(self, count: int, message: str) -> None:
        if count <= _MAX_WARNINGS:
            log.warning("%s%s", message, " (further ones are counted, not shown)" if count == _MAX_WARNINGS else "")

    def _check_bad(self, stats: PairingStats) -> None:
        """Fail once more than ``max_bad_fraction`` of the frames so far were bad (after 10)."""
        bad = stats.bad_messages + stats.bad_frames
        seen = bad + stats.frames
        if seen >= 10 and bad > self.config.max_bad_fraction * seen:
            raise RecordingError(f"{self.path}: {bad} of {seen} frames so far could not be decoded, more than "
                                 f"source.max_bad_fraction = {self.config.max_bad_fraction}: the recording is "
                                 "too damaged to use")

    def _make_frame(self, index, stamp, cmsg, dmsg, K, objs, label, T_world_cam) -> Frame:
        K3, _, _ = K
        rgb = self.decode_color(cmsg)
        depth = self.decode_depth(dmsg)
        if depth.shape != rgb.shape[:2]:
            depth = self._upsample_depth(depth, rgb.shape[:2])
        if depth.shape != rgb.shape[:2]:
            raise RecordingError(f"{self.path}: depth {self.streams.depth.topic} is {depth.shape[1]}x{depth.shape[0]} "
                                 f"but colour {self.streams.color.topic} is {rgb.shape[1]}x{rgb.shape[0]}; "
                                 "depth must be registered to the colour camera")
        gt = None
        if objs is not None or label is not None or T_world_cam is not None:
            gt = GroundTruth(objects=list(objs or []), label=label, T_world_cam=T_world_cam)
        return Frame(index=index, stamp_ns=stamp, rgb=rgb, depth=depth, K=K3, frame_id=_frame_id(cmsg), gt=gt)


def _integer_factor(small: tuple, big: tuple) -> int:
    """k when ``big`` is exactly k times ``small`` in both dimensions (k >= 2), else 0."""
    (h, w), (H, W) = small, big
    if h <= 0 or w <= 0 or H % h or W % w or H // h != W // w or H // h < 2:
        return 0
    return H // h


def open_recording(path: str | os.PathLike, config: Optional[StreamConfig] = None) -> Recording:
    """Open an RGB-D MCAP. Raises a RecordingError subclass naming what was found if it has none."""
    return Recording(path, config or StreamConfig())
