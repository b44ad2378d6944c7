"""Evaluation plots (PNG, matplotlib): accuracy-threshold curves as the paper's Fig. 4/5,
jitter over time, and per-object trajectories."""
from __future__ import annotations

import os

import numpy as np

__all__ = ["write_plots"]


def write_plots(data, report: dict, out_dir: str) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from evaluation.stability import relative_pose_errors
    from evaluation.summary import SOURCES, sym_transforms
    os.makedirs(out_dir, exist_ok=True)
    files = []
    thr = np.linspace(0, 0.1, 201)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for src, curves in report.get("_curves", {}).items():
        for ax, key, title in ((axes[0], "_adds", "ADD-S"), (axes[1], "_add_or_adds", "ADD(S)")):
            d = np.asarray(curves[key])
            ax.plot(thr * 100, [(d < t).mean() * 100 if d.size else 0 for t in thr], label=src)
            ax.set(xlabel="distance threshold (cm)", ylabel="accuracy (%)", title=title, xlim=(0, 10), ylim=(0, 100))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    files.append(os.path.join(out_dir, "accuracy_threshold.png"))
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    names = sorted({s.name for s in data.series["estimates"]})
    for name in names:
        fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        for src in SOURCES:
            for s in [s for s in data.series.get(src, []) if s.name == name][:1]:
                rot, tr = relative_pose_errors(s.T_est, s.T_gt, sym_transforms(data, s))
                axes[0].plot(tr * 1000, label=src)
                axes[1].plot(rot, label=src)
        axes[0].set(ylabel="jitter t (mm)", title=f"{name}: frame-to-frame jitter (RPE, delta 1)")
        axes[1].set(ylabel="jitter R (deg)", xlabel="frame pair")
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.legend()
        fig.tight_layout()
        files.append(os.path.join(out_dir, f"jitter_{name}.png"))
        fig.savefig(files[-1], dpi=100)
        plt.close(fig)
        fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
        first = [s for s in data.series["estimates"] if s.name == name][0]
        for i, ax in enumerate(axes):
            ax.plot(first.T_gt[:, i, 3], "k-", lw=2, label="ground truth")
            for src in SOURCES:
                for s in [s for s in data.series.get(src, []) if s.name == name][:1]:
                    ax.plot(s.T_est[:, i, 3], ".-" if src == "estimates" else "-", ms=3, lw=1, label=src)
            ax.set(ylabel=f"{'xyz'[i]} (m, camera)")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        axes[0].set_title(f"{name}: trajectory in the camera frame")
        axes[-1].set_xlabel("frame")
        fig.tight_layout()
        files.append(os.path.join(out_dir, f"trajectory_{name}.png"))
        fig.savefig(files[-1], dpi=100)
        plt.close(fig)
    return files
