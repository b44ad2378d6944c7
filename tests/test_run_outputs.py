"""The output of `csa6d run` is never the input, and is checked before any stage starts."""
import os
import subprocess
import sys

import pytest

from pipeline.config import load_config
from pipeline.errors import PipelineError
from pipeline.inprocess import run_inprocess
from pipeline.outputs import check_output_path
from tests.helpers import write_synth_recording


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    return write_synth_recording(tmp_path_factory.mktemp("out") / "in.mcap", 3, 2, 96, 72)


def test_the_input_is_never_the_output(rec, tmp_path):
    size = os.path.getsize(rec)
    r = subprocess.run([sys.executable, "-m", "pipeline", "run", rec, "-o", rec, "--estimator", "oracle"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "is the input recording" in r.stderr and "Traceback" not in r.stderr
    assert os.path.getsize(rec) == size                                  # untouched
    link = tmp_path / "hard.mcap"
    os.link(rec, link)
    with pytest.raises(PipelineError, match="the same file"):
        check_output_path(rec, str(link))
    sym = tmp_path / "sym.mcap"
    sym.symlink_to(rec)
    with pytest.raises(PipelineError, match="is the input"):
        check_output_path(rec, str(sym))


def test_bad_output_places_are_refused_before_start(rec, tmp_path):
    with pytest.raises(PipelineError, match="does not exist"):
        check_output_path(rec, str(tmp_path / "nope" / "o.mcap"))
    with pytest.raises(PipelineError, match="is a folder"):
        check_output_path(rec, str(tmp_path))
    check_output_path(rec, str(tmp_path / "fine.mcap"))


def test_output_appears_only_when_finalised(rec, tmp_path):
    out = tmp_path / "o.mcap"
    out.write_bytes(b"an older good result")
    run_inprocess(rec, str(out), load_config(overrides=["estimate.estimator=oracle"]))
    assert out.stat().st_size > 1000 and not (tmp_path / "o.mcap.part").exists()
