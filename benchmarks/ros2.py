"""ROS 2 over rmw_zenoh: a live camera on a ROS 2 graph through ``csa6d run ros2``, seen by a listener.

Per real video of ../shared/data/ycbv-sample (0000, 0001; frames 1-20, looped with fresh stamps so
that the camera runs as long as the run): a RealSense-like camera node written from rmw_zenoh's
specification (benchmarks.ros2_peers) publishes colour, aligned depth (16UC1) and camera_info at
``--hz``; ``csa6d run ros2 -o LIVE.mcap --objects ycbv --ros2 --duration S`` (default configuration,
live) takes what it can and publishes its results as ROS 2 topics; a listener from the same
specification checks every /csa6d/tracks message (its token, attachment, and bytes against LIVE.mcap).
Then ``csa6d run LIVE.mcap -o AGAIN.mcap --objects ycbv`` poses the same frames offline. Both are
evaluated against the converted recording's ground truth of the frames the live run took.

    python -m benchmarks ros2 [--hz 5] [--duration 20] [--frames 20] [--keep DIR] [--set K=V ...]

Columns: frames sent by the camera / taken by the run; estimates ADD-S / ADD(S) AUC and false
objects, live against offline on the same frames; track messages the listener got with a valid
token and attachment, byte-equal to the output, of those written; the ROS 2 publishing cost.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import struct
import subprocess
import sys
import tempfile
import time

from benchmarks.plain import SAMPLE, _cells, _csa6d, _summary, print_table


def _looped(conv: str, out: str, loops: int) -> str:
    """``conv``'s frames ``loops`` times, each pass with stamps after the last (ground truth kept)."""
    from recordings.reader import open_recording
    from recordings.writer import RecordingWriter
    rec = open_recording(conv)
    frames = list(rec.frames())
    period = (frames[-1].stamp_ns - frames[0].stamp_ns) // max(1, len(frames) - 1)
    span = frames[-1].stamp_ns - frames[0].stamp_ns + period
    with RecordingWriter(out, rec.catalogue) as w:
        for k in range(loops):
            for i, f in enumerate(frames):
                w.write_frame(dataclasses.replace(f, stamp_ns=f.stamp_ns + k * span, index=k * len(frames) + i))
    return out


def _subset(gt: str, taken: str, out: str) -> str:
    """The frames of ``gt`` whose stamps ``taken`` has (the frames a live run took)."""
    from recordings.reader import open_recording
    from recordings.writer import RecordingWriter
    stamps = {f.stamp_ns for f in open_recording(taken).frames()}
    rec = open_recording(gt)
    with RecordingWriter(out, rec.catalogue) as w:
        for f in rec.frames():
            if f.stamp_ns in stamps:
                w.write_frame(f)
    return out


def _listener_check(listener, live: str, zid_prefix: str = "") -> tuple[int, int]:
    """(track messages the listener got that are valid and byte-equal to LIVE's, messages in LIVE)."""
    import xxhash
    from mcap.reader import make_reader
    from benchmarks.ros2_peers import HASH
    with open(live, "rb") as f:
        written = [m.data for _, _, m in make_reader(f).iter_messages(topics=["/csa6d/tracks"])]
    key = "0/csa6d/tracks/vision_msgs::msg::dds_::Detection3DArray_/" + HASH["vision_msgs/msg/Detection3DArray"]
    tokens = [k for kind, k in listener.tokens if kind == "PUT" and k.split("/")[5:6] == ["MP"]
              and k.split("/")[9] == "%csa6d%tracks" and k.endswith("/" + HASH["vision_msgs/msg/Detection3DArray"]
                                                                   + "/::,10:,:,:,,")]
    if len(tokens) != 1:
        return 0, len(written)
    gid = xxhash.xxh3_128_intdigest(tokens[0].encode())
    gid = struct.pack("<QQ", gid & (2**64 - 1), gid >> 64)
    got = [(p, a) for k, p, a, _ in listener.samples if k == key]
    ok = sum(1 for i, ((p, a), w) in enumerate(zip(got, written), start=1)
             if p == w and a is not None and len(a) == 33 and struct.unpack_from("<qB", a, 8)[1] == 16
             and struct.unpack_from("<q", a)[0] == i and a[17:] == gid)
    return ok, len(written)


def main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks ros2")
    ap.add_argument("--hz", type=float, default=5.0, help="the camera's rate")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of stream per video")
    ap.add_argument("--frames", type=int, default=20, help="frames per video (looped)")
    ap.add_argument("--keep", default=None, help="keep the recordings and results in this folder")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override for the live run")
    a = ap.parse_args(argv)
    if not os.path.isdir(SAMPLE):
        print(f"no {SAMPLE}: nothing to run")
        return 0
    from benchmarks.ros2_peers import SpecCamera, SpecListener
    from evaluation.summary import report
    from pipeline.evaluate import collect
    from recordings.reader import open_recording
    d = a.keep or tempfile.mkdtemp(prefix="bench-ros2-")
    os.makedirs(d, exist_ok=True)
    rows, pooled = [], {"live": None, "offline": None}
    totals = [0, 0, 0, 0]           # frames sent, frames taken, track messages valid at the listener, written
    loops = int(a.duration * a.hz / a.frames) + 3
    for v in ("0000", "0001"):
        conv = os.path.join(d, f"ycbv-{v}.mcap")
        if not os.path.exists(conv):
            _csa6d("convert", "ycbv", os.path.join(SAMPLE, "data", v), conv, "--models", os.path.join(SAMPLE, "models"),
                   "--frames", f"1:{a.frames}")
        gt = _looped(conv, os.path.join(d, f"ycbv-{v}-looped.mcap"), loops)
        cam = SpecCamera(list(open_recording(gt).frames()), hz=a.hz, own_stamps=True)
        listener = SpecListener()
        live, again = os.path.join(d, f"live-{v}.mcap"), os.path.join(d, f"again-{v}.mcap")
        cam.thread.start()
        try:
            r = subprocess.run([sys.executable, "-m", "pipeline", "run", "ros2", "-o", live, "--objects", "ycbv", "--ros2",
                                "--duration", str(a.duration), "--no-progress", "--set",
                                f'ros2.connect=["{cam.endpoint}", "{listener.endpoint}"]',
                                *[x for kv in a.set for x in ("--set", kv)]],
                               capture_output=True, text=True)
            time.sleep(0.5)
        finally:
            cam.close()
            listener.close()
        if r.returncode:
            raise SystemExit(f"csa6d run ros2 failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}")
        s_live = _summary(live)
        ok, written = _listener_check(listener, live)
        _csa6d("run", live, "-o", again, "--objects", "ycbv", "--no-progress")
        taken = s_live.get("frames", 0)
        gt_taken = _subset(gt, live, os.path.join(d, f"ycbv-{v}-taken.mcap"))
        totals[0] += len(cam.sent)
        totals[1] += taken
        totals[2] += ok
        totals[3] += written
        r2 = s_live.get("ros2", {})
        for kind, out in (("live", live), ("offline", again)):
            data = collect(gt_taken, out, smooth=False)
            pooled[kind] = data if pooled[kind] is None else pooled[kind].merge(data)
            e = _cells(report(data), "estimates")
            rows.append(f"| {v} | {kind} | {len(cam.sent)} / {taken} | {e[0]} | {e[1]} | {e[2]} | "
                        + (f"{ok} of {written} | {r2.get('median_ms', float('nan')):.2f} |" if kind == "live" else "– | – |"))
    for kind in ("live", "offline"):
        e = _cells(report(pooled[kind]), "estimates")
        rows.append(f"| both | {kind} | {totals[0]} / {totals[1]} | {e[0]} | {e[1]} | {e[2]} | "
                    + (f"{totals[2]} of {totals[3]} | |" if kind == "live" else "– | – |"))
    print_table(["video", "run", "frames sent / taken", "estimates ADD-S / ADD(S)", "missed", "false objects",
                 "track messages valid at the listener", "ROS 2 publishing ms (median per frame)"], rows,
                d if a.keep else None)
    return 0
