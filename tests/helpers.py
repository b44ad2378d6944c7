"""Small synthetic data for tests (no downloads)."""
from __future__ import annotations

import numpy as np

from recordings.catalogue import Catalogue, ObjectInfo, Symmetry
from recordings.frame import Frame, GroundTruth, ObjectPose
from geometry.transforms import make_T, quat_wxyz_to_matrix

SHARED = __import__("pathlib").Path(__file__).resolve().parents[1].parent / "shared"
YCBV = SHARED / "data" / "ycbv-sample"
THIRD_PARTY = SHARED / "data" / "mcap-third-party"


def default_sigint() -> None:
    """``preexec_fn`` of a child the test interrupts: SIGINT's default disposition. A shell that
    starts the suite in the background leaves SIGINT ignored, and a child inherits that (the
    product keeps honouring it, as it should for its users)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def tiny_catalogue(seed: int = 0) -> Catalogue:
    rng = np.random.default_rng(seed)
    return Catalogue([
        ObjectInfo(1, "alpha", 0.12, Symmetry(), points=rng.normal(scale=0.03, size=(40, 3))),
        ObjectInfo(2, "beta", 0.2, Symmetry("continuous", axis=(0, 0, 1.0)), points=rng.normal(scale=0.05, size=(30, 3))),
    ])


def random_pose(rng) -> np.ndarray:
    return make_T(quat_wxyz_to_matrix(rng.normal(size=4)), rng.normal(scale=0.2, size=3) + [0, 0, 0.8])


def make_frames(n: int = 4, h: int = 24, w: int = 32, seed: int = 0, period_ns: int = 33_333_333,
                t0: int = 1_000_000_000) -> list[Frame]:
    rng = np.random.default_rng(seed)
    K = np.array([[40.0, 0, w / 2], [0, 40.0, h / 2], [0, 0, 1]])
    out = []
    for i in range(n):
        gt = GroundTruth([ObjectPose("alpha", random_pose(rng), "alpha"), ObjectPose("beta", random_pose(rng), "beta")],
                         rng.integers(0, 3, (h, w), dtype=np.uint8), random_pose(rng))
        out.append(Frame(i, t0 + i * period_ns, rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                         (rng.random((h, w)) * 3).astype(np.float32), K, "cam", gt))
    return out


# Tiny synthetic training and validation sources for the training-config tests.
SYNTH_TRAIN_VAL_TOML = """
[[data.train]]
kind = "synth"
seeds = [1]
frames = 2
width = 160
height = 120

[[data.val]]
kind = "synth"
seeds = [900]
frames = 1
width = 160
height = 120
"""


def write_synth_recording(path, frames: int, seed: int, width: int, height: int) -> str:
    """Render a synthetic sequence into an MCAP recording; returns the path as a string."""
    from recordings.synth import SynthConfig, generate
    from recordings.writer import RecordingWriter
    cat, it = generate(SynthConfig(frames=frames, seed=seed, width=width, height=height))
    with RecordingWriter(path, cat) as w:
        for f in it:
            w.write_frame(f)
    return str(path)
