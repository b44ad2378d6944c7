"""Pre-flight: every refusal a recording can get, before any stage process starts.

    pre = preflight("plain.mcap", cfg)       # raises PreflightError (one line, exit 2)
    cfg = pre.cfg                            # topics pinned, segment.segmenter "auto" resolved
    print(pre.describe())

Checked, each naming the file, the topic and what was expected: colour, depth and camera_info
found (:func:`recordings.streams.detect_streams`, the drivers' names); their schemas parse and
their first messages decode (an encoding not supported, an RVL ``compressedDepth``); the
camera_info's intrinsics are finite and non-zero; depth and colour have the same size (or depth
an integer fraction of it); the objects: the recording's catalogue, or ``source.objects`` (a
model set or a comma list), and a pose network that knows them; the segmentation network where
``segment.segmenter`` resolves to it.
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Optional

from recordings import decode as D
from recordings.catalogue import Catalogue
from recordings.errors import BadMessageError, RecordingError
from recordings.mcap_io import Decoders, iter_raw
from recordings.reader import Recording, open_recording
from recordings.streams import Streams

from .config import PipelineConfig
from .errors import PipelineError

__all__ = ["Preflight", "PreflightError", "preflight", "preflight_ros2"]

log = logging.getLogger(__name__)

_FIRST_MESSAGES = 5          # a topic is refused when none of its first this many messages decodes


class PreflightError(PipelineError):
    """A recording refused before the run: one line naming the file, topic and what was expected."""


@dataclass
class Preflight:
    cfg: PipelineConfig          # the run's configuration: topics pinned, segmenter resolved
    streams: Streams
    catalogue: Catalogue
    objects_from: str            # "the recording's catalogue" or "model set ycbv (--objects ...)"
    segmenter_why: str
    color_size: tuple            # (width, height)
    depth_size: tuple

    def describe(self) -> list[str]:
        st = self.streams
        seg = self.cfg.segment
        size = f", {self.color_size[0]}x{self.color_size[1]}" if self.color_size[0] else ""
        return [f"  input            colour {st.color.topic} ({st.color.schema_name}{size}), depth {st.depth.topic} "
                f"({st.depth.schema_name}), camera_info {st.camera_info.topic}",
                f"  topics chosen    {st.why}",
                f"  segmenter chosen {seg.segmenter}: {self.segmenter_why}"]


def _first_decoded(rec: Recording) -> dict:
    """The first decodable message of the colour, depth and camera_info topics, decoded as the
    reader decodes them; a topic none of whose first :data:`_FIRST_MESSAGES` messages decodes is
    refused with the last reason (an unsupported encoding at once: it concerns every message)."""
    st, path = rec.streams, rec.path
    decode = {st.color.topic: ("colour", rec.decode_color), st.depth.topic: ("depth", rec.decode_depth),
              st.camera_info.topic: ("camera_info", lambda m: D.camera_matrix(m, f"{path}: topic {st.camera_info.topic}"))}
    got: dict = {}
    tries = dict.fromkeys(decode, 0)
    errors: dict = {}
    dec = Decoders()
    for schema, channel, message in iter_raw(path, list(decode), rec.scan.indexed):
        t = channel.topic
        if t in got or tries[t] >= _FIRST_MESSAGES:
            continue
        tries[t] += 1
        try:
            got[t] = decode[t][1](dec.decode(schema, channel, message))
        except BadMessageError as e:          # this message (or its schema): the next ones may decode
            errors[t] = str(e) if str(e).startswith(path) else f"{path}: {e}"
        if all(k in got or tries[k] >= _FIRST_MESSAGES for k in decode):
            break
    for t, (what, _) in decode.items():
        if t not in got:
            raise PreflightError(errors.get(t) or f"{path}: topic {t}: no {what} message in the file")
    return {what: got[t] for t, (what, _) in decode.items()}


def _objects(cfg: PipelineConfig, rec_catalogue: Optional[Catalogue], streams: Streams, path: str):
    from .model_choice import describe_model_sets, default_search_path, find_model_sets, objects_catalogue
    spec = cfg.source.objects
    if spec:
        cat, mset = objects_catalogue(spec, cfg.base_dir)
        if rec_catalogue is not None and streams.gt_label is not None:
            clash = [f"{o.name} ({o.index} here, {rec_catalogue.by_name(o.name).index} in the recording)"
                     for o in cat if o.name in rec_catalogue and rec_catalogue.by_name(o.name).index != o.index]
            if clash:
                raise PreflightError(f"{path}: --objects {spec}: label values differ from the recording's own "
                                     f"catalogue for {', '.join(clash)}; run without --objects")
        return cat, f"model set {mset.name} (--objects {spec})"
    if rec_catalogue is None:
        sets = find_model_sets(default_search_path(cfg.base_dir))
        raise PreflightError(f"{path}: the recording has no object catalogue (metadata csa6d.objects): name the "
                             f"objects to look for with --objects SET or --objects NAME,NAME (source.objects); the "
                             f"model sets: {describe_model_sets(sets)}")
    return rec_catalogue, "the recording's catalogue"


def preflight(path: str, cfg: PipelineConfig) -> Preflight:
    """Check ``path`` for ``cfg``'s run (see the module doc); raises :class:`PreflightError`."""
    try:
        rec = open_recording(path, cfg.source.stream_config())
    except RecordingError as e:
        raise PreflightError(str(e)) from None
    st = rec.streams
    first = _first_decoded(rec)                 # the camera_info's intrinsics are checked in decoding it
    rgb, depth = first["colour"], first["depth"]
    (h, w), (dh, dw) = rgb.shape[:2], depth.shape[:2]
    if (dh, dw) != (h, w) and not (h % dh == 0 and w % dw == 0 and h // dh == w // dw):
        others = [c.topic for c in rec.scan.channels if "depth" in c.topic.lower() and c.topic != st.depth.topic]
        raise PreflightError(f"{path}: depth {st.depth.topic} is {dw}x{dh} but colour {st.color.topic} is {w}x{h}: "
                             "expected depth registered to the colour camera (the same size); "
                             + (f"other depth topics: {', '.join(others)} (--depth TOPIC)" if others else
                                "the file has no other depth topic (record the driver's aligned/registered depth)"))
    catalogue, objects_from = _objects(cfg, rec.catalogue, st, path)
    seg, why = _networks(cfg, catalogue, st, path)
    s = cfg.source
    out = dataclasses.replace(
        cfg, source=dataclasses.replace(s, color_topic=st.color.topic, depth_topic=st.depth.topic,
                                        camera_info_topic=st.camera_info.topic),
        segment=dataclasses.replace(cfg.segment, segmenter=seg))
    return Preflight(out, st, catalogue, objects_from, why, (w, h), (dw, dh))


def _networks(cfg: PipelineConfig, catalogue: Catalogue, st: Streams, path: str) -> tuple[str, str]:
    """The segmenter ``segment.segmenter`` resolves to and why; the pose and segmentation
    networks that know the objects are found (else refused here)."""
    from .model_choice import AUTO, choose_model_set, default_search_path, find_model_sets, resolve_checkpoint
    if cfg.estimate.estimator == "csa6d" and cfg.estimate.csa6d.checkpoint == AUTO:
        choose_model_set(find_model_sets(default_search_path(cfg.base_dir)), catalogue.names, "pose")
    seg = cfg.segment.segmenter
    if seg == "auto":
        seg = "label" if st.gt_label is not None else "network"
        why = (f"auto: the recording's label topic {st.gt_label.topic}" if st.gt_label is not None
               else "auto: the recording has no label topic")
    else:
        why = "segment.segmenter"
    if seg == "label" and st.gt_label is None:
        raise PreflightError(f"{path}: segment.segmenter = \"label\" but the recording has no label topic "
                             "(/ground_truth/label): use --segmenter network or auto")
    if seg == "network":
        resolve_checkpoint(cfg.segment.checkpoint, "segmentation", cfg.base_dir, catalogue.names)   # refused here
    return seg, why


def preflight_ros2(cfg: PipelineConfig) -> Preflight:
    """``csa6d run ros2``: the camera publishers found on the ROS 2 graph (waiting up to
    ``ros2.discovery_timeout_s``) and their topics pinned, the objects (``--objects``) and networks
    checked; the run is live, and the camera topics are copied into the output (a recording of
    inputs and results). Images are decoded only once the run has started."""
    from .ros2.camera import SOURCE_NODE_SUFFIX, discover_camera
    from .ros2.node import Node
    node = Node(cfg.ros2, base_dir=cfg.base_dir, suffix=SOURCE_NODE_SUFFIX)
    try:
        topics = discover_camera(node, cfg.source.stream_config(), cfg.ros2.discovery_timeout_s)
    except RecordingError as e:
        raise PreflightError(str(e)) from None
    finally:
        node.close()
    st, where = topics.streams, topics.where
    catalogue, objects_from = _objects(cfg, None, st, where)
    seg, why = _networks(cfg, catalogue, st, where)
    s = cfg.source
    out = dataclasses.replace(
        cfg, source=dataclasses.replace(s, color_topic=st.color.topic, depth_topic=st.depth.topic,
                                        camera_info_topic=st.camera_info.topic, realtime=True),
        segment=dataclasses.replace(cfg.segment, segmenter=seg), sink=dataclasses.replace(cfg.sink, copy_input=True))
    return Preflight(out, st, catalogue, objects_from, why, (0, 0), (0, 0))
