"""Sink stage: writes estimates, tracks and /tf (and optionally the input camera topics)
into the output MCAP, in frame order, each frame exactly once.

The writer is finalised by ``close()`` whatever happened before; frames that arrive out of
order wait in a buffer (offline mode delivers in order; the buffer is a safeguard), and
duplicates are counted and dropped.
"""
from __future__ import annotations

import json
import logging
import os
import time
from typing import Optional

import numpy as np

from recordings import ros2_msgs as M
from recordings import topics as T
from recordings.catalogue import Catalogue
from geometry.transforms import matrix_to_quat_wxyz
from recordings.writer import RecordingWriter

from ..config import PipelineConfig, config_to_dict
from ..foxglove_scene import ANNOTATIONS_TOPIC, SCENE_TOPIC
from ..wire import Packet

__all__ = ["SinkStage", "detections_of"]

log = logging.getLogger(__name__)


def detections_of(items: list[dict], default_score: float = 1.0) -> list[dict]:
    out = []
    for e in items:
        out.append({"name": e["name"], "T": np.asarray(e["T"], float).reshape(4, 4),
                    "score": float(e.get("confidence", default_score)),
                    "id": str(e.get("track_id", e.get("id", ""))),
                    "covariance": np.asarray(e["cov"], float).reshape(6, 6) if e.get("cov") is not None else None})
    return out


def partial_path(output_path: str) -> str:
    """Where the sink writes until the file is finalised: ``OUT.mcap.part`` beside it."""
    return os.fspath(output_path) + ".part"


class SinkStage:
    name = "sink"

    def __init__(self, cfg: PipelineConfig, output_path: str, catalogue: Optional[Catalogue],
                 estimator_label: str = "", realtime: bool = False):
        self.cfg = cfg
        self.output_path = output_path
        self.realtime = realtime
        # written under a temporary name and renamed into place once finalised: a run that dies
        # never leaves a half file where a good one was
        self.part_path = partial_path(output_path)
        self.writer = RecordingWriter(self.part_path, catalogue, compression=cfg.sink.compression,
                                      chunk_size=256 * 1024)
        self.writer.open()
        self.estimator_label = estimator_label
        self.next_seq = 0
        self.pending: dict[int, Packet] = {}
        self.frames = 0
        self.duplicates = 0
        self.resend_requests = 0            # lost frames asked for again (the runner counts them here)
        self.eos_meta: Optional[dict] = None
        self.stage_ms: dict[str, list[float]] = {}
        self.latency_ms: list[float] = []
        self.frames_posed = 0       # frames written with at least one track ...
        self.frames_measured = 0    # ... and with at least one estimate of that frame
        self.track_ids: set[str] = set()
        self.drops: dict[str, int] = {}
        self.own_rejections = None          # Zenoh layout: () -> the sink process's dropped messages (pipeline.envelope)
        self.first_stamp = self.last_stamp = None
        self.closed = False
        self.t_start = time.perf_counter()
        self.t_first_write = self.t_last_write = 0.0
        self.track_resets: list[int] = []     # frames (seq) at which a restarted track stage began
        self.scene = None
        if cfg.sink.foxglove:
            from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
            from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
            from ..foxglove_scene import SceneBuilder
            self.scene = SceneBuilder(catalogue)
            self._foxglove_types = (SceneUpdate, ImageAnnotations)     # imported once, not per frame
        self.foxglove_ms: list[float] = []
        self.live = None
        self.live_errors = 0
        if cfg.sink.live_view:
            from ..live_view import LiveView
            self.live = LiveView(cfg.sink.live_view, catalogue, cfg.sink.live_image_hz, cfg.sink.live_image_width)
        self.live_ms: list[float] = []
        self.ros2 = None
        if cfg.ros2.publish:                 # the results as ROS 2 topics too (pipeline.ros2)
            from ..ros2.results import ResultPublisher
            self.ros2 = ResultPublisher(cfg.ros2, cfg.base_dir)
        self.write_ms: list[float] = []           # the sink's time per frame written (all topics)
        self.packet_ms: list[float] = []          # Zenoh layout: per packet received, decode + step + acknowledgements
        if estimator_label == "oracle":
            self.writer.write_metadata("csa6d.estimator", {
                "estimator": "oracle",
                "warning": "ORACLE estimator: ground truth plus configured noise; for tests and tracker benchmarks only"})
        elif estimator_label:
            self.writer.write_metadata("csa6d.estimator", {"estimator": estimator_label})
        self.writer.write_metadata("csa6d.config", {"toml_json": json.dumps(config_to_dict(cfg))})
        from ..model_choice import models_record
        self.models = models_record(cfg, catalogue, estimator_label)
        self.writer.write_metadata("csa6d.models", self.models)

    @property
    def done(self) -> bool:
        return self.eos_meta is not None and not self.pending and not self.missing

    @property
    def missing(self) -> bool:
        """Offline: frame ``next_seq`` is lost -- a later one (or the end marker, counting the
        frames) arrived and it did not, although frames travel in order."""
        if self.realtime or self.closed:
            return False
        if self.pending and self.next_seq not in self.pending:
            return True
        return self.eos_meta is not None and self.next_seq < int(self.eos_meta.get("frames", 0) or 0)

    def step(self, p: Packet) -> list[int]:
        """Take one packet; returns the seqs written now (for acknowledgements)."""
        if p.is_eos:
            if self.eos_meta is not None:
                return []
            self.eos_meta = dict(p.meta)
            for k, v in p.meta.get("drops", {}).items():
                self.drops[k] = self.drops.get(k, 0) + int(v)
            if self.realtime:
                return self._flush_all()
            return self._flush_ready()
        if p.seq in self.pending or p.seq < self.next_seq:     # memory bounded by the frames waiting
            self.duplicates += 1
            return []
        p.meta["t_sink_ns"] = time.time_ns()
        self.pending[p.seq] = p
        return self._flush_all() if self.realtime else self._flush_ready()

    def _flush_ready(self) -> list[int]:
        written = []
        while self.next_seq in self.pending:
            self._write(self.pending.pop(self.next_seq))
            written.append(self.next_seq)
            self.next_seq += 1
        return written

    def _flush_all(self) -> list[int]:
        written = []
        for s in sorted(self.pending):
            self._write(self.pending.pop(s))
            written.append(s)
            self.next_seq = s + 1
        return written

    def _write(self, p: Packet) -> None:
        if p.meta.get("track_reset"):
            self.track_resets.append(int(p.seq))
            log.warning("sink: the track stage was restarted: track ids and filters start anew at frame %d", p.seq)
        now = time.perf_counter()
        self._write_started = now
        self.t_first_write = self.t_first_write or now
        self.t_last_write = now
        w, s, fid = self.writer, p.stamp_ns, p.frame_id
        ests = p.meta.get("estimates", [])
        tracks = p.meta.get("tracks", [])
        est_msg = M.detection3d_array_msg(s, fid, detections_of(ests))
        track_msg = M.detection3d_array_msg(s, fid, detections_of(tracks))
        w.write(T.ESTIMATES, M.DETECTION3D_ARRAY, est_msg, s)
        w.write(T.TRACKS, M.DETECTION3D_ARRAY, track_msg, s)
        tfs = []
        if p.meta.get("T_world_cam") is not None:
            tfs.append(_tf(s, T.WORLD_FRAME, fid, np.asarray(p.meta["T_world_cam"]).reshape(4, 4)))
        for tr in tracks:
            self.track_ids.add(str(tr.get("track_id")))
            if tr.get("status", "confirmed") == "confirmed":
                tfs.append(_tf(s, fid, f"{tr['name']}_{tr.get('track_id', '')}", np.asarray(tr["T"]).reshape(4, 4)))
        tf_msg = {"transforms": tfs} if tfs else None
        if tf_msg is not None:
            w.write(T.TF, M.TF_MESSAGE, tf_msg, s)
        if self.ros2 is not None:
            self.ros2.publish(est_msg, track_msg, tf_msg)
        ann = self._write_foxglove(p, tracks) if self.scene is not None else None
        if self.live is not None:
            t_live = time.perf_counter()
            try:
                self.live.publish(p, tracks, ann)          # the annotations are the same: built once
            except Exception as e:          # a viewer problem never costs the run its output
                self.live_errors += 1
                if self.live_errors == 1:
                    log.warning("sink: live view: %s (further errors are counted)", e)
            self.live_ms.append((time.perf_counter() - t_live) * 1e3)
        if self.cfg.sink.copy_input and "rgb" in p.arrays:
            K = np.asarray(p.meta["K"]).reshape(3, 3)
            rgb, depth = np.asarray(p.arrays["rgb"]), np.asarray(p.arrays["depth"], np.float32)
            w.write(T.COLOR, M.IMAGE, M.image_msg(rgb, "rgb8", s, fid), s)
            w.write(T.DEPTH, M.IMAGE, M.image_msg(depth, "32FC1", s, fid), s)
            w.write(T.CAMERA_INFO, M.CAMERA_INFO, M.camera_info_msg(K, rgb.shape[1], rgb.shape[0], s, fid), s)
        self.frames += 1
        self.frames_posed += bool(tracks)
        self.frames_measured += bool(ests)
        self.write_ms.append((time.perf_counter() - self._write_started) * 1e3)
        self.first_stamp = s if self.first_stamp is None else self.first_stamp
        self.last_stamp = s
        for k, v in p.meta.get("stage_ms", {}).items():
            self.stage_ms.setdefault(k, []).append(float(v))
        t_src = p.meta.get("t_source_ns")
        if t_src is not None:
            self.latency_ms.append((p.meta["t_sink_ns"] - t_src) / 1e6)

    def _write_foxglove(self, p: Packet, tracks: list[dict]):
        """Write the scene and image annotations of one frame (pipeline.foxglove_scene); returns
        the annotations in wire form (None without K and image size)."""
        t0 = time.perf_counter()
        SceneUpdate, ImageAnnotations = self._foxglove_types
        s = p.stamp_ns
        scene = self.scene.scene_update_bytes(s, tracks)
        if scene:                        # nothing new: models, labels and deletions stay as they are
            self.writer.write_protobuf(SCENE_TOPIC, SceneUpdate, s, scene)
        ann = self.scene.frame_annotations(p, tracks)
        if ann is not None:
            self.writer.write_protobuf(ANNOTATIONS_TOPIC, ImageAnnotations, s, ann)
        self.foxglove_ms.append((time.perf_counter() - t0) * 1e3)
        return ann

    def summary(self) -> dict:
        def stats(v):
            a = np.asarray(v, float)
            return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)),
                    "mean_ms": float(a.mean())} if a.size else {}
        wall = time.perf_counter() - self.t_start
        late = int(np.sum(np.asarray(self.latency_ms, float) > self.cfg.sink.late_ms)) if self.realtime else 0
        out = {"frames": self.frames, "frames_posed": self.frames_posed, "frames_measured": self.frames_measured,
               "frames_late": late, "late_ms": self.cfg.sink.late_ms,
               "expected_frames": (self.eos_meta or {}).get("frames"),
               "duplicates": self.duplicates, "resend_requests": self.resend_requests + sum((self.eos_meta or {}).get("resend_requests", {}).values()), "tracks": len(self.track_ids - {"", "None"}),
               "drops": self.drops, "transport_drops": self._transport_drops(),
               "input_dropped": (self.eos_meta or {}).get("input_dropped", {}), "stage_time": {k: stats(v) for k, v in self.stage_ms.items()},
               "latency": stats(self.latency_ms), "estimator": self.estimator_label,
               "mode": "live" if self.realtime else "offline", "complete": self.done,
               "sink_wall_s": wall, "stream_fps": self._stream_fps(), "track_resets_at": list(self.track_resets),
               "models": dict(self.models)}
        if self.own_rejections is not None:     # every stage's foreign/malformed messages dropped
            from ..envelope import merge_rejections
            out["rejected"] = merge_rejections([*(self.eos_meta or {}).get("rejected", {}).values(), self.own_rejections()])
        out["sink_write_ms"] = stats(self.write_ms)
        if self.foxglove_ms:
            out["foxglove_ms"] = stats(self.foxglove_ms)      # part of sink_write_ms
        if self.packet_ms:
            out["sink_packet_ms"] = stats(self.packet_ms)     # the stage's whole work per packet (Zenoh)
        if self.live is not None:
            out["live_view"] = {"endpoint": f"{self.live.host}:{self.live.port}", "errors": self.live_errors,
                                "frames": self.live.frames, "images_sent": self.live.images_sent,
                                "images_skipped": self.live.images_skipped, **stats(self.live_ms)}
        if self.ros2 is not None:
            out["ros2"] = self.ros2.summary()
        if (self.eos_meta or {}).get("ros2_camera"):
            out["ros2_camera"] = dict(self.eos_meta["ros2_camera"])
        if (self.eos_meta or {}).get("estimate_counts"):
            out["estimates_by"] = dict(self.eos_meta["estimate_counts"])   # refine mode: network / refined objects
        if (self.eos_meta or {}).get("partial_frames"):     # live, replicas sharing the objects: a part missing
            out["partial_frames"] = int(self.eos_meta["partial_frames"])
        return out

    def _stream_fps(self) -> Optional[float]:
        """Frames per second over the stream: between the first and the last frame written
        (process start and stop excluded); None with fewer than two frames."""
        span = self.t_last_write - self.t_first_write
        return (self.frames - 1) / span if self.frames > 1 and span > 0 else None

    def _transport_drops(self) -> int:
        """Frames neither written nor counted by a stage (live mode: dropped by the network)."""
        exp = (self.eos_meta or {}).get("frames")
        if exp is None or not self.realtime:
            return 0
        return max(0, int(exp) - self.frames - sum(self.drops.values()))

    def close(self, extra: Optional[dict] = None) -> dict:
        """Write whatever waits, the run summary, and finalise the file. Safe to call twice."""
        if self.closed:
            return self.summary()
        self.closed = True
        try:
            if self.pending:
                log.warning("sink: %d frames arrived but frames before them never did; writing them anyway",
                            len(self.pending))
                self._flush_all()
            summ = self.summary()
            if extra:
                summ.update(extra)
            self.writer.write_metadata("csa6d.run", {"summary_json": json.dumps(summ)})
            return summ
        finally:
            self.writer.close()
            os.replace(self.part_path, self.output_path)
            if self.live is not None:
                self.live.close()
            if self.ros2 is not None:
                self.ros2.close()


def _tf(stamp: int, parent: str, child: str, Tm: np.ndarray) -> dict:
    w, x, y, z = matrix_to_quat_wxyz(Tm[:3, :3])
    return {"header": M.header(stamp, parent), "child_frame_id": child,
            "transform": {"translation": {"x": float(Tm[0, 3]), "y": float(Tm[1, 3]), "z": float(Tm[2, 3])},
                          "rotation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}}}
