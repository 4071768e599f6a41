"""Pose errors and their summaries: translation error (m), rotation error (deg), medians,
means and the shares of frames within the usual thresholds."""

from __future__ import annotations

import numpy as np

THRESHOLDS = ((0.05, 5.0), (0.10, 10.0), (0.25, 25.0))  # (metres, degrees)


def translation_error(t_pred: np.ndarray, t_true: np.ndarray) -> np.ndarray:
    """Euclidean distance (N,) in metres between (N, 3) translations."""
    t_pred, t_true = np.asarray(t_pred, float), np.asarray(t_true, float)
    if t_pred.shape != t_true.shape or t_pred.shape[-1] != 3:
        raise ValueError(f"expected two (N, 3) arrays, got {t_pred.shape} and {t_true.shape}")
    return np.linalg.norm(t_pred - t_true, axis=-1)


def rotation_error_deg(q_pred: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Angle (N,) in degrees between (N, 4) quaternions: 2 arccos |<q1, q2>| (normalised first)."""
    q_pred, q_true = np.asarray(q_pred, float), np.asarray(q_true, float)
    if q_pred.shape != q_true.shape or q_pred.shape[-1] != 4:
        raise ValueError(f"expected two (N, 4) arrays, got {q_pred.shape} and {q_true.shape}")
    q_pred = q_pred / np.linalg.norm(q_pred, axis=-1, keepdims=True)
    q_true = q_true / np.linalg.norm(q_true, axis=-1, keepdims=True)
    d = np.clip(np.abs(np.sum(q_pred * q_true, axis=-1)), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(d))


def threshold_key(m: float, deg: float) -> str:
    return f"within_{round(m * 100)}cm_{deg:g}deg"


def summarize_errors(t_err_m: np.ndarray, r_err_deg: np.ndarray) -> dict:
    """Median / mean errors and threshold shares (fractions in [0, 1]) as a flat dict."""
    t = np.asarray(t_err_m, float)
    r = np.asarray(r_err_deg, float)
    if t.shape != r.shape or t.ndim != 1 or t.size == 0:
        raise ValueError(f"expected two equal non-empty 1-D arrays, got {t.shape} and {r.shape}")
    out = {
        "frames": int(t.size),
        "median_translation_m": float(np.median(t)),
        "median_rotation_deg": float(np.median(r)),
        "mean_translation_m": float(np.mean(t)),
        "mean_rotation_deg": float(np.mean(r)),
    }
    for m, deg in THRESHOLDS:
        out[threshold_key(m, deg)] = float(np.mean((t <= m) & (r <= deg)))
    return out
