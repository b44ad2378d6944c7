"""Installed, not editable: the wheel carries the code, the default configuration and the model
sets (checkpoints, catalogues, model cards) as package data, and `csa6d` run from another folder
finds them there."""
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_code_package_is_listed_for_the_wheel():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {str(p.parent.relative_to(ROOT)).replace(os.sep, ".")
             for room in ("configuration", "recordings", "csa6d", "tracking", "pipeline") for p in
             (ROOT / room).rglob("__init__.py")}
    assert found <= listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"
    assert "csa6d_models" in listed


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The wheel built from this tree, installed into a folder of its own (no editable finder)."""
    d = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                        str(d), str(ROOT)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next(d.glob("csa6d-*.whl"))
    target = d / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                        str(wheel)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    return wheel, target


def test_the_wheel_carries_config_and_model_sets(installed):
    wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ["pipeline/config.toml", "csa6d_models/ycbv/manifest.toml", "csa6d_models/ycbv/csa6d-ycbv.pt",
              "csa6d_models/ycbv/seg-ycbv-textured.pt", "csa6d_models/ycbv/README.md",
              "csa6d_models/ycbv/catalogue/objects.json", "csa6d_models/ycbv/catalogue/models/025_mug.ply",
              "csa6d_models/ycbv/catalogue/points/025_mug.ply",
              "csa6d_models/ycbv/catalogue/LICENSE-YCB-models-CC-BY-4.0.txt",
              "csa6d_models/demo/manifest.toml", "csa6d_models/demo/csa6d-small.pt",
              "csa6d_models/demo/catalogue/models/box.ply"]:
        assert f in names, f
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in names)


def test_installed_csa6d_runs_from_another_folder_on_package_data(installed, tmp_path):
    _, target = installed
    env = {**os.environ, "PYTHONPATH": str(target)}
    code = ("import pipeline, csa6d_models, sys; from pipeline.model_choice import packaged_models_dir; "
            "from pipeline.config import DEFAULT_CONFIG; print(pipeline.__file__); print(packaged_models_dir()); "
            "print(DEFAULT_CONFIG)")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    where = r.stdout.split()
    assert all(w.startswith(str(target)) for w in where), where          # none from the source tree
    r = subprocess.run([sys.executable, "-m", "pipeline", "run", "--print-config"], cwd=tmp_path, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith(f"# csa6d run --print-config: {target}/pipeline/config.toml")
    # a plain bag from a camera driver, with the demo set's objects, from a folder with no models/ in it
    from recordings.plain import write_plain
    from tests.helpers import write_synth_recording
    rec = write_synth_recording(tmp_path / "s.mcap", 2, 5, 96, 72)
    write_plain(rec, tmp_path / "plain.mcap")
    r = subprocess.run([sys.executable, "-m", "pipeline", "run", "plain.mcap", "-o", "out.mcap", "--objects", "demo",
                        "--in-process", "--no-progress"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "segmenter        network models/demo/seg-small.pt (model set demo)" in r.stdout
    assert "estimator csa6d:models/demo/csa6d-small.pt" in r.stdout
    assert (tmp_path / "out.mcap").is_file()
