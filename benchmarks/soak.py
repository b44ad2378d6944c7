"""Long-run memory: ``python -m benchmarks soak [--frames 20000] [--live] [--width 64 --height 48]``.

Writes a synthetic recording of N frames (a short render repeated with new stamps), runs
``csa6d run`` on it with the oracle estimator (offline, or live with ``--live``) and samples
the resident memory (VmRSS) of every stage process every few seconds; prints RSS over time
per stage and whether each stayed within +-10 % of its level after warm-up (the first 20 %
of the run). Not part of ``python -m benchmarks`` without a name, and not in CI: 20,000 frames
take several minutes.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

STAGE_ORDER = ("sink", "track", "estimate", "segment", "source")    # the orchestrator starts them in this order


def _write_recording(path: str, frames: int, width: int, height: int) -> None:
    from recordings.synth import SynthConfig, generate
    from recordings.writer import RecordingWriter
    cat, it = generate(SynthConfig(frames=30, seed=5, width=width, height=height))
    base = list(it)
    with RecordingWriter(path, cat) as w:
        for i in range(frames):
            f = base[i % len(base)]
            f.index, f.stamp_ns = i, 1_700_000_000_000_000_000 + int(i * 1e9 / 30)
            w.write_frame(f)


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{d}/cmdline", "rb") as fh:
                cmd = fh.read()
        except OSError:
            continue
        if int(fields[1]) == pid and b"spawn_main" in cmd:
            out.append(int(d))
    return sorted(out)


def _rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks soak", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--height", type=int, default=48)
    ap.add_argument("--live", action="store_true", help="replay in live mode (at 4x the recorded rate)")
    ap.add_argument("--interval", type=float, default=5.0, help="seconds between samples")
    args = ap.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix="csa6d-soak-")
    rec, out = os.path.join(tmp, "soak.mcap"), os.path.join(tmp, "out.mcap")
    t0 = time.perf_counter()
    _write_recording(rec, args.frames, args.width, args.height)
    print(f"recording: {args.frames} frames {args.width}x{args.height} in {time.perf_counter() - t0:.0f} s ({rec})")
    cmd = [sys.executable, "-m", "pipeline", "run", rec, "-o", out, "--estimator", "oracle", "--no-progress"]
    if args.live:
        cmd += ["--realtime", "4"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    samples: list[tuple[float, dict[str, float]]] = []
    names: dict[int, str] = {}
    t0 = time.perf_counter()
    while p.poll() is None:
        time.sleep(args.interval)
        kids = _children(p.pid)
        if len(kids) >= len(STAGE_ORDER) and not names:
            names = {pid: STAGE_ORDER[k] for k, pid in enumerate(kids[:len(STAGE_ORDER)])}
        if names:
            rss = {n: _rss_mb(pid) for pid, n in names.items()}
            if all(v == v for v in rss.values()):          # all stages still up
                samples.append((time.perf_counter() - t0, rss))
    stdout, stderr = p.communicate()
    print(stdout.strip())
    if p.returncode != 0:
        print(stderr.strip()[-2000:], file=sys.stderr)
        return 1
    if len(samples) < 4:
        print("too few samples (run too short): raise --frames or lower --interval")
        return 1
    stages = [n for n in reversed(STAGE_ORDER)]
    print(f"\nRSS (MB) over time, {'live' if args.live else 'offline'} mode:")
    print(f"{'t (s)':>7} " + " ".join(f"{n:>9}" for n in stages))
    step = max(1, len(samples) // 12)
    for t, rss in samples[::step] + ([samples[-1]] if (len(samples) - 1) % step else []):
        print(f"{t:7.0f} " + " ".join(f"{rss.get(n, float('nan')):9.1f}" for n in stages))
    warm = samples[max(1, len(samples) // 5):]
    ok_all = True
    for n in stages:
        ref = warm[0][1].get(n, float("nan"))
        vals = [s[1].get(n, float("nan")) for s in warm]
        vals = [v for v in vals if v == v]
        if not vals:
            continue
        dev = max(abs(v - ref) for v in vals) / ref * 100
        ok = dev <= 10.0
        ok_all &= ok
        print(f"[{'PASS' if ok else 'FAIL'}] {n}: after warm-up {ref:.1f} MB, largest change {dev:.1f} % (<= 10 %)")
    return 0 if ok_all else 1


if __name__ == "__main__":
    raise SystemExit(main())
