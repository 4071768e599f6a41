"""Figures drawn from datasets on disk. `conv_depth_figure` is the paper's Fig. 2: a raw depth
map beside its 11x11 convolution, and the point clouds back-projected from each, where the
convolution leaves points floating between surfaces at every depth edge."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simloc.errors import SimlocError
from simloc.format import CameraRig, frame_stem, read_camera_json, read_depth_png, sequence_dir_name
from simloc.sensors.blur import box_blur_depth


def backproject(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points of the valid pixels (pixel centres at u + 0.5)."""
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u]
    return np.column_stack([(u + 0.5 - K[0, 2]) / K[0, 0] * z, (v + 0.5 - K[1, 2]) / K[1, 1] * z, z])


def edge_fraction(raw: np.ndarray, blurred: np.ndarray, tol: float = 0.05) -> float:
    """Share of blurred pixels more than `tol` (relative) away from the raw depth: smeared points."""
    ok = (raw > 0) & (blurred > 0)
    return float(np.mean(np.abs(blurred[ok] - raw[ok]) > tol * raw[ok]))


def _parse_frame(frame: str | None) -> tuple[int, int]:
    if frame is None:
        return 1, 0
    try:
        seq, idx = frame.split("/")
        return int(seq.replace("seq-", "").replace("sequence", "")), int(idx.replace("frame-", ""))
    except ValueError:
        raise SimlocError(f"--frame expects SEQ/INDEX such as 1/120 or seq-01/frame-000120, got {frame!r}") from None


def conv_depth_figure(data: str | Path, frame: str | None, out: str | Path, kernel: int = 11,
                      use_ideal: bool = False, max_points: int = 20000, seed: int = 0) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = Path(data)
    seq, idx = _parse_frame(frame)
    stem = data / sequence_dir_name(seq) / frame_stem(idx)
    path = stem.with_name(stem.name + (".depth.ideal.png" if use_ideal else ".depth.png"))
    raw = read_depth_png(path)
    if not np.any(raw > 0):
        raise SimlocError(f"{path}: the depth map has no valid pixel")
    cam = data / "camera.json"
    rig = read_camera_json(cam) if cam.is_file() else CameraRig.seven_scenes_default()
    K = rig.depth.scaled(raw.shape[1] / rig.width, raw.shape[0] / rig.height).matrix()
    blurred = box_blur_depth(raw, kernel)
    blurred[raw == 0] = 0  # compare the same pixels
    valid = raw > 0
    P_raw, P_blur = backproject(raw, K), backproject(blurred, K)  # same pixels, same order
    smeared_px = (np.abs(blurred - raw) > 0.05 * raw)[valid]
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(P_raw), min(max_points, len(P_raw)), replace=False)
    P_raw, P_blur, smeared_px = P_raw[pick], P_blur[pick], smeared_px[pick]
    vmax = float(np.percentile(raw[valid], 99))
    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5))
    rows = [("raw depth", raw, P_raw, np.zeros(len(P_raw), bool)),
            (f"{kernel}x{kernel} convolution", blurred, P_blur, smeared_px)]
    for row, (name, d, P, bad) in enumerate(rows):
        im = ax[row, 0].imshow(np.where(d > 0, d, np.nan), cmap="turbo", vmin=0, vmax=vmax)
        ax[row, 0].set_title(f"{name} (m)")
        ax[row, 0].axis("off")
        fig.colorbar(im, ax=ax[row, 0], fraction=0.035)
        for col, (a, b, xl, yl) in enumerate([(P[:, 0], P[:, 2], "x (m)", "z (m)"),
                                              (P[:, 2], -P[:, 1], "z (m)", "-y (m)")], start=1):
            ax[row, col].scatter(a[~bad], b[~bad], s=0.3, c="0.45")
            ax[row, col].scatter(a[bad], b[bad], s=1.0, c="red", label="> 5 % off the surface")
            ax[row, col].set_title(f"{name}: {'top' if col == 1 else 'side'} view")
            ax[row, col].set_xlabel(xl)
            ax[row, col].set_ylabel(yl)
            ax[row, col].set_aspect("equal")
        if bad.any():
            ax[row, 1].legend(loc="upper right", markerscale=6)
    smeared = edge_fraction(raw, blurred)
    fig.suptitle(f"{path.relative_to(data)}: {100 * smeared:.1f} % of the convolved points are more than 5 % "
                 f"away from the surface they came from")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(out)
    return {"out": str(out), "frame": str(path), "smeared_fraction": smeared}
