"""csa6d run over many recordings: outputs per input, a broken one named, re-runs skip finished ones."""
import os
import subprocess
import sys

from pipeline.batch import is_complete
from tests.helpers import write_synth_recording


def test_batch_of_three_with_one_broken_and_a_resumed_rerun(tmp_path):
    inp = tmp_path / "in"
    inp.mkdir()
    write_synth_recording(inp / "a.mcap", 3, 1, 96, 72)
    write_synth_recording(inp / "b.mcap", 3, 2, 96, 72)
    (inp / "c.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 10)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "pipeline", "run", str(inp), "-o", str(out), "--estimator", "oracle", "--in-process",
           "--jobs", "2"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert "3 recordings: 2 done, 0 skipped (complete already), 1 failed" in r.stdout
    line = next(l for l in r.stdout.splitlines() if l.startswith("c.mcap"))
    assert "failed" in line and "c.mcap" in line.split("failed", 1)[1]       # the error names the file
    assert is_complete(str(out / "a.mcap")) and is_complete(str(out / "b.mcap"))
    import json
    from recordings.results import read_metadata
    cfg = json.loads(read_metadata(str(out / "b.mcap"), "csa6d.config")["toml_json"])
    assert cfg["run"]["run_id"] == "b"                 # each run keyed apart (runs sharing a router)
    mtime = os.path.getmtime(out / "a.mcap")
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert "2 skipped" in r.stdout and os.path.getmtime(out / "a.mcap") == mtime
    # csa6d eval over the same set: a row per recording, the report pooled, the missing result named
    js = tmp_path / "pooled.json"
    r = subprocess.run([sys.executable, "-m", "pipeline", "eval", str(inp), str(out), "--no-smooth", "--json", str(js)],
                       capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    rows = {l.split("|")[1].strip(): l for l in r.stdout.splitlines() if l.startswith("| ") and ".mcap" in l}
    assert set(rows) == {"a.mcap", "b.mcap", "c.mcap"}
    n = [int(rows[f].split("|")[2]) for f in ("a.mcap", "b.mcap")]
    assert min(n) > 0
    assert str(out / "c.mcap") in rows["c.mcap"] and str(out / "c.mcap") in r.stderr
    pooled = json.load(open(js))["all"]["estimates"]
    assert pooled["instances"] == sum(n) and pooled["missed"] == 0
