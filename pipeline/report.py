"""Human-readable run summaries."""
from __future__ import annotations

__all__ = ["format_summary"]


def format_summary(s: dict, output: str = "") -> str:
    lines = [f"run summary ({s.get('mode', '?')} mode, estimator {s.get('estimator', '?')}"
             f"{', ' + s['layout'] if s.get('layout') else ''})"]
    exp = s.get("expected_frames")
    lines.append(f"  frames written   {s.get('frames', 0)}" + (f" of {exp}" if exp is not None else "") +
                 (f"  -> {output}" if output else ""))
    wall = s.get("stream_s") or s.get("wall_s") or s.get("sink_wall_s")
    if s.get("stream_fps"):             # first to last frame written: the same measure in every layout
        lines.append(f"  throughput       {s['stream_fps']:.1f} frames/s over the stream"
                     + (f" ({s['wall_s']:.1f} s in all, start and stop included"
                        + (f"; {s['start_s']:.1f} s until every stage was ready" if s.get("start_s") else "") + ")"
                        if s.get("wall_s") else ""))
    elif wall and s.get("frames"):
        lines.append(f"  throughput       {s['frames'] / wall:.1f} frames/s over {wall:.1f} s"
                     + (f" (plus {s['wall_s'] - s['stream_s']:.1f} s to start and stop the stages)"
                        if s.get("stream_s") and s.get("wall_s") else ""))
    lines.append(f"  tracks           {s.get('tracks', 0)}")
    if "frames_posed" in s:
        lines.append(f"  frames posed     {s['frames_posed']} (a track), measured {s.get('frames_measured', 0)} (an estimate)"
                     + (f", late {s.get('frames_late', 0)} (written over {s.get('late_ms', 0):.0f} ms after the source sent "
                        "them)" if s.get("mode") == "live" else ""))
    by = s.get("estimates_by") or {}
    if by.get("searches_behind") or by.get("searches_deferred"):
        lines.append(f"  searches behind  {by.get('searches_behind', 0)} (live: new objects searched while the tracked "
                     f"ones were refined), deferred {by.get('searches_deferred', 0)}")
    m = s.get("models") or {}
    if m:
        seg = m.get("segmenter", "?")
        if m.get("segmentation_checkpoint"):
            seg += f" {m['segmentation_checkpoint']}" + (f" (model set {m['model_set']})" if m.get("model_set") else "")
        lines.append(f"  segmenter        {seg}")
        lines.append(f"  objects from     {m.get('objects', '?')}")
    drops = s.get("drops") or {}
    if s.get("mode") == "live":
        lines.append("  dropped          " + ", ".join(f"{k} {v}" for k, v in drops.items()) +
                     f", transport {s.get('transport_drops', 0)}")
    rej = s.get("rejected")
    if rej is not None:
        lines.append(f"  foreign/malformed messages dropped: {rej.get('dropped', 0)} on {rej.get('keys', 0)} keys")
    r2 = s.get("ros2")
    if r2:
        lines.append(f"  ROS 2            node {r2.get('node')} on domain {r2.get('domain')}: {r2.get('messages', 0)} messages "
                     f"on {', '.join(r2.get('topics', []))}" + (f", {r2['errors']} failed" if r2.get("errors") else ""))
    cam = s.get("ros2_camera")
    if cam:
        lines.append(f"  ROS 2 camera     {cam.get('frames', 0)} frames from {cam.get('color')} + {cam.get('depth')}"
                     + (", skipped: " + ", ".join(f"{k} {v}" for k, v in cam["skipped"].items()) if cam.get("skipped") else ""))
    lost = {k: v for k, v in (s.get("input_dropped") or {}).items() if v}
    if lost:
        lines.append("  input frames lost " + ", ".join(f"{k} {v}" for k, v in lost.items()))
    if s.get("duplicates"):
        lines.append(f"  duplicates       {s['duplicates']} (ignored)")
    st = s.get("stage_time") or {}
    if st:
        lines.append("  stage            median ms    p95 ms")
        for k, v in st.items():
            if v:
                lines.append(f"  {k:<16} {v['median_ms']:9.2f} {v['p95_ms']:9.2f}")
    lat = s.get("latency") or {}
    if lat:
        lines.append(f"  end-to-end       {lat['median_ms']:9.2f} {lat['p95_ms']:9.2f}")
    if s.get("aborted") or s.get("complete") is False:
        lines.append("  INCOMPLETE: the run stopped before the end of the stream")
    return "\n".join(lines)
