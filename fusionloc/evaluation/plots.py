"""Figures of an evaluation (PNG, matplotlib Agg): error CDFs, a top view of true and
predicted trajectories (as the paper's Figs. 3-5), errors along each sequence, and the
training curves of a run."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def plot_error_cdf(t_err_m: np.ndarray, r_err_deg: np.ndarray, path: Path, title: str = "") -> None:
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, e, label in ((axes[0], t_err_m, "translation error (m)"),
                         (axes[1], r_err_deg, "rotation error (deg)")):
        s = np.sort(e)
        ax.plot(s, np.arange(1, len(s) + 1) / len(s))
        ax.axvline(np.median(s), ls="--", c="gray", lw=0.8)
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of frames")
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 1)
    fig.suptitle(title or "error CDF")
    _save(fig, path)


def top_view_axes(t: np.ndarray) -> tuple[int, int]:
    """The two world axes with the largest spread of positions (the floor plane for z-up
    scenes; for real 7-Scenes, whose up axis is not z, the spread picks the floor too)."""
    order = np.argsort(-np.var(t, axis=0))
    a, b = sorted(order[:2].tolist())
    return a, b


def plot_trajectories(t_true: np.ndarray, t_pred: np.ndarray, sequences: np.ndarray,
                      path: Path, title: str = "") -> None:
    a, b = top_view_axes(t_true)
    names = "xyz"
    seqs = sorted(set(sequences.tolist()))
    fig, axes = plt.subplots(1, len(seqs), figsize=(4.2 * len(seqs), 4.2), squeeze=False)
    for ax, s in zip(axes[0], seqs):
        m = sequences == s
        ax.plot(t_true[m, a], t_true[m, b], "-", c="tab:green", lw=1.5, label="ground truth")
        ax.plot(t_pred[m, a], t_pred[m, b], ".", c="tab:red", ms=2.5, alpha=0.7, label="predicted")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"{names[a]} (m)")
        ax.set_ylabel(f"{names[b]} (m)")
        ax.set_title(f"sequence {s}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(title or "top view")
    _save(fig, path)


def plot_errors_along(t_err_m: np.ndarray, r_err_deg: np.ndarray, sequences: np.ndarray,
                      frame_index: np.ndarray, path: Path, title: str = "") -> None:
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for s in sorted(set(sequences.tolist())):
        m = sequences == s
        o = np.argsort(frame_index[m])
        axes[0].plot(frame_index[m][o], t_err_m[m][o], lw=0.8, label=f"seq {s}")
        axes[1].plot(frame_index[m][o], r_err_deg[m][o], lw=0.8)
    axes[0].set_ylabel("translation error (m)")
    axes[1].set_ylabel("rotation error (deg)")
    axes[1].set_xlabel("frame")
    axes[0].legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title or "errors along the sequence")
    _save(fig, path)


def plot_training_curves(metrics_csv: Path, path: Path) -> None:
    with open(metrics_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    ep = [int(r["epoch"]) for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    axes[0].plot(ep, [float(r["train_loss"]) for r in rows])
    axes[0].set_ylabel("training loss")
    val = [(int(r["epoch"]), float(r["val_median_translation_m"])) for r in rows
           if r.get("val_median_translation_m")]
    if val:
        axes[1].plot(*zip(*val), marker="o")
    axes[1].set_ylabel("validation median translation error (m)")
    for ax in axes:
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    _save(fig, path)
