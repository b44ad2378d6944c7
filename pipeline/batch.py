"""Many recordings in one command: ``csa6d run A.mcap B.mcap DIR/ -o OUT_DIR [--jobs N]``.

Each input runs as its own ``csa6d run`` process (a failure stays with its recording), at most
``jobs`` at a time, with the run id named after it (``run.run_id``, unless given: runs sharing
a router keep their keys apart); the output of ``X.mcap`` is ``OUT_DIR/X.mcap``. An output that is already
complete (its ``csa6d.run`` summary says so) is skipped, so a batch is resumable. Returns one
row per input for the summary table; the exit code is non-zero when any input failed.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Sequence

from .errors import PipelineError

__all__ = ["BatchRow", "expand_inputs", "run_batch", "format_batch", "is_complete", "run_id_for"]


@dataclass
class BatchRow:
    input: str
    output: str
    status: str              # done | skipped | failed
    frames: int = 0
    seconds: float = 0.0
    error: str = ""


def expand_inputs(paths: Sequence[str]) -> list[str]:
    """Files and folders (their ``*.mcap``, sorted) -> the list of recordings, in order."""
    out: list[str] = []
    for p in paths:
        if os.path.isdir(p):
            out += sorted(os.path.join(p, f) for f in os.listdir(p) if f.endswith(".mcap"))
        elif os.path.isfile(p):
            out.append(p)
        else:
            raise PipelineError(f"{p}: no such file or folder")
    if not out:
        raise PipelineError(f"no .mcap recordings in {', '.join(paths)}")
    names = [os.path.basename(p) for p in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PipelineError(f"several inputs are named {', '.join(dup)}: their outputs would collide in one folder")
    return out


def is_complete(path: str) -> bool:
    """Whether ``path`` is a finalised csa6d output of a run that read its whole input."""
    from recordings.results import read_metadata
    try:
        md = read_metadata(path, "csa6d.run")
    except Exception:
        return False
    if not md or "summary_json" not in md:
        return False
    s = json.loads(md["summary_json"])
    return bool(s.get("complete")) and s.get("frames") == s.get("expected_frames")


def run_id_for(path: str) -> str:
    """A Zenoh-safe run id from a recording's file name (``0048.mcap`` -> ``0048``)."""
    stem = os.path.splitext(os.path.basename(path))[0]
    return re.sub(r"[^A-Za-z0-9_-]", "_", stem) or "run"


def _one(inp: str, out: str, args: Sequence[str]) -> BatchRow:
    if is_complete(out):
        return BatchRow(inp, out, "skipped")
    t = time.perf_counter()
    if not any(a.replace(" ", "").startswith("run.run_id=") for a in args):
        args = [*args, "--set", f'run.run_id="{run_id_for(inp)}"']   # concurrent runs on one router stay apart
    cmd = [sys.executable, "-m", "pipeline", "run", inp, "-o", out, "--no-progress", *args]
    r = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode != 0:
        err = (r.stderr.strip().splitlines() or [f"exit code {r.returncode}"])[-1]
        return BatchRow(inp, out, "failed", seconds=dt, error=err)
    frames = 0
    for line in r.stdout.splitlines():
        if line.strip().startswith("frames written"):
            frames = int(line.split()[2])
    return BatchRow(inp, out, "done", frames, dt)


def run_batch(inputs: Sequence[str], out_dir: str, args: Sequence[str] = (), jobs: int = 1) -> list[BatchRow]:
    """Run every input (see the module doc); ``args`` are passed to each ``csa6d run``."""
    if jobs < 1:
        raise PipelineError(f"--jobs {jobs}: expected at least 1")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise PipelineError(f"-o {out_dir}: with several inputs the output must be a folder")
    os.makedirs(out_dir, exist_ok=True)
    pairs = [(i, os.path.join(out_dir, os.path.basename(i))) for i in inputs]
    for i, o in pairs:
        if os.path.exists(o) and os.path.samefile(i, o):
            raise PipelineError(f"output {o} would be the input {i}: choose another output folder")
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(lambda io: _one(io[0], io[1], args), pairs))


def format_batch(rows: Sequence[BatchRow]) -> str:
    w = max(len(os.path.basename(r.input)) for r in rows)
    lines = [f"{'recording':<{w}}  {'status':<8} {'frames':>6} {'frames/s':>8}  output / error"]
    for r in rows:
        fps = f"{r.frames / r.seconds:.1f}" if r.status == "done" and r.seconds > 0 else "-"
        lines.append(f"{os.path.basename(r.input):<{w}}  {r.status:<8} {r.frames:>6} {fps:>8}  "
                     f"{r.error if r.status == 'failed' else r.output}")
    n = {s: sum(r.status == s for r in rows) for s in ("done", "skipped", "failed")}
    lines.append(f"{len(rows)} recordings: {n['done']} done, {n['skipped']} skipped (complete already), "
                 f"{n['failed']} failed")
    return "\n".join(lines)
