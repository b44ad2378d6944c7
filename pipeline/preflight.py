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
from recordings.errors import RecordingError
from recordings.mcap_io import Decoders, iter_raw
from recordings.reader import open_recording
from recordings.streams import StreamConfig, Streams

from .config import PipelineConfig
from .errors import PipelineError

__all__ = ["Preflight", "PreflightError", "preflight", "stream_config"]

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
        return [f"  input            colour {st.color.topic} ({st.color.schema_name}, {self.color_size[0]}x"
                f"{self.color_size[1]}), depth {st.depth.topic} ({st.depth.schema_name}), camera_info "
                f"{st.camera_info.topic}",
                f"  topics chosen    {st.why}",
                f"  segmenter chosen {seg.segmenter}: {self.segmenter_why}"]


def stream_config(cfg: PipelineConfig) -> StreamConfig:
    s = cfg.source
    return StreamConfig(s.color_topic, s.depth_topic, s.camera_info_topic, s.sync_tolerance_ms,
                        max_bad_fraction=s.max_bad_fraction, reorder_window_s=s.reorder_window_s)


def _first_decoded(path: str, streams: Streams, indexed: bool) -> dict:
    """The first decodable message of the colour, depth and camera_info topics, decoded into
    arrays; a topic none of whose first messages decodes is refused with the last reason."""
    wanted = {streams.color.topic: "colour", streams.depth.topic: "depth", streams.camera_info.topic: "camera_info"}
    got: dict = {}
    tries = {t: 0 for t in wanted}
    errors: dict = {}
    dec = Decoders()
    where = lambda t: f"{path}: topic {t}"
    for schema, channel, message in iter_raw(path, list(wanted), indexed):
        t = channel.topic
        if t in got or tries[t] >= _FIRST_MESSAGES:
            if len(got) == len(wanted) or all(tries[k] >= _FIRST_MESSAGES or k in got for k in wanted):
                break
            continue
        tries[t] += 1
        try:
            msg = dec.decode(schema, channel, message)
        except Exception as e:       # mcap_ros2 raises NotImplementedError & co for a schema it cannot parse
            errors[t] = (f"{where(t)}: messages of type {schema.name if schema else '?'} cannot be decoded "
                         f"({type(e).__name__}: {e}); expected a parseable {channel.message_encoding} schema")
            continue
        try:
            if t == streams.color.topic:
                got[t] = (D.decode_compressed_color(msg, where(t)) if streams.color_compressed
                          else D.decode_color(msg, where(t)))
            elif t == streams.depth.topic:
                got[t] = (D.decode_compressed_depth(msg, where(t)) if streams.depth_compressed
                          else D.decode_depth(msg, where(t)))
            else:
                got[t] = D.camera_matrix(msg, where(t))
        except D.UnsupportedEncodingError:
            raise
        except RecordingError as e:       # a bad message: the next ones may be good
            errors[t] = str(e)
        if len(got) == len(wanted):
            break
    for t, what in wanted.items():
        if t not in got:
            raise PreflightError(errors.get(t) or f"{where(t)}: no {what} message in the file")
    return {what: got[t] for t, what in wanted.items()}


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
        rec = open_recording(path, stream_config(cfg))
    except RecordingError as e:
        raise PreflightError(str(e)) from None
    st = rec.streams
    first = _first_decoded(path, st, rec.scan.indexed)
    rgb, depth = first["colour"], first["depth"]
    K, _, _ = first["camera_info"]
    (h, w), (dh, dw) = rgb.shape[:2], depth.shape[:2]
    if (dh, dw) != (h, w) and not (h % dh == 0 and w % dw == 0 and h // dh == w // dw):
        others = [c.topic for c in rec.scan.channels if "depth" in c.topic.lower() and c.topic != st.depth.topic]
        raise PreflightError(f"{path}: depth {st.depth.topic} is {dw}x{dh} but colour {st.color.topic} is {w}x{h}: "
                             "expected depth registered to the colour camera (the same size); "
                             + (f"other depth topics: {', '.join(others)} (--depth TOPIC)" if others else
                                "the file has no other depth topic (record the driver's aligned/registered depth)"))
    catalogue, objects_from = _objects(cfg, rec.catalogue, st, path)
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
    s = cfg.source
    out = dataclasses.replace(
        cfg, source=dataclasses.replace(s, color_topic=st.color.topic, depth_topic=st.depth.topic,
                                        camera_info_topic=st.camera_info.topic),
        segment=dataclasses.replace(cfg.segment, segmenter=seg))
    del K
    return Preflight(out, st, catalogue, objects_from, why, (w, h), (dw, dh))
