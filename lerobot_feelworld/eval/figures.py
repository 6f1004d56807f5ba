"""PNG figures of a `feelworld-eval` report (Fig. 4 and Fig. 5 of the paper, frames, clouds)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

HORIZON_METRICS = (
    ("latent_l1", "latent L1 (MAE)"),
    ("latent_psnr", "latent PSNR (dB)"),
    ("latent_ssim", "latent SSIM"),
    ("pixel_psnr", "PSNR (dB)"),
    ("pixel_ssim", "SSIM"),
    ("lpips", "LPIPS"),
    ("pixel_mae", "MAE (pixels)"),
    ("tactile_latent_l1", "tactile latent L1"),
    ("chamfer_mm", "Chamfer (mm)"),
)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """Lay out, write (100 dpi) and close a figure; -> its path."""
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    _plt().close(fig)
    return path


def horizon_figure(results: dict[str, dict], path: Path) -> Path | None:
    """Each metric against the rollout horizon, one line per checkpoint (Fig. 4)."""
    plt = _plt()
    present = [
        (k, label)
        for k, label in HORIZON_METRICS
        if any(r["horizons"][h].get(k) is not None for r in results.values() for h in r["horizons"])
    ]
    if not present:
        return None
    cols = min(3, len(present))
    rows = (len(present) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.3 * cols, 3.2 * rows), squeeze=False)
    for ax, (key, label) in zip(axes.flat, present, strict=False):
        for name, r in results.items():
            hs = sorted(int(h) for h in r["horizons"])
            ys = [r["horizons"][str(h)].get(key) for h in hs]
            pts = [(h, y) for h, y in zip(hs, ys, strict=True) if y is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), "o-", label=name)
        ax.set(title=label, xlabel="autoregressive steps")
        ax.set_xscale("log")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(present) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle("Open-loop rollout error against the horizon")
    return _save(fig, path)


def timeline_figure(name: str, result: dict[str, Any], episode: str, cameras: list[str], path: Path) -> Path:
    """Predicted and true contact and slip, the gate, and touch's gated contribution to each
    view over one episode (Fig. 5 b-e). Predictions are one step ahead."""
    plt = _plt()
    tl = result["timelines"][episode]
    f = np.asarray(tl["frame"])
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    ax = axes[0]
    if tl["contact_true"] is not None:
        ax.step(f, tl["contact_true"], where="mid", color="k", label="true contact")
    if tl["contact_pred"] is not None:
        ax.plot(f, tl["contact_pred"], color="tab:blue", label="predicted contact p")
    if tl["gate_input"] is not None:
        ax.step(
            f,
            np.asarray(tl["gate_input"]) * 0.9 + 0.05,
            where="mid",
            color="tab:gray",
            ls="--",
            label="gate g of the frame fed (t-1)",
        )
    ax.set(ylim=(-0.05, 1.05), title="contact")
    ax.legend(fontsize=8, loc="upper left")
    ax = axes[1]
    if tl["slip_true"] is not None:
        ax.step(f, tl["slip_true"], where="mid", color="k", label="true slip")
    if tl["slip_pred"] is not None:
        ax.plot(f, tl["slip_pred"], color="tab:red", label="predicted slip p")
    ax.set(ylim=(-0.05, 1.05), title="slip")
    ax.legend(fontsize=8, loc="upper left")
    ax = axes[2]
    if tl["gate_contribution"] is not None:
        contrib = np.asarray(tl["gate_contribution"])
        for v, cam in enumerate(cameras):
            ax.plot(f, contrib[:, v], label=cam)
        ax.legend(fontsize=8, loc="upper left")
        ax.set(title="gated touch-to-vision update ||g * CrossAttn(z_o, z_tau)|| per view")
    else:
        ax.text(
            0.5, 0.5, result["skipped"].get("gate_contribution", "n/a"), ha="center", transform=ax.transAxes
        )
        ax.set(title="gated touch-to-vision update")
    axes[-1].set(xlabel="frame")
    missing = [result["skipped"][k] for k in ("contact", "slip") if k in result["skipped"]]
    fig.suptitle(
        f"{name}, episode {episode}" + (f"\n({'; '.join(sorted(set(missing)))})" if missing else ""),
        fontsize=9,
    )
    return _save(fig, path)


def strip_figure(results: dict[str, dict], path: Path) -> Path | None:
    """Decoded predicted frames against the real ones at each horizon."""
    rows = [(n, r["strip"]) for n, r in results.items() if "pred" in r.get("strip", {})]
    if not rows:
        return None
    plt = _plt()
    ref = rows[0][1]
    hs = ref["horizons"]
    fig, axes = plt.subplots(
        len(rows) + 1, len(hs), figsize=(1.8 * len(hs), 1.7 * (len(rows) + 1)), squeeze=False
    )
    for j, h in enumerate(hs):
        axes[0, j].imshow(ref["real"][j].transpose(1, 2, 0))
        axes[0, j].set_title(f"+{h}", fontsize=8)
    axes[0, 0].set_ylabel("real", fontsize=8)
    for i, (n, s) in enumerate(rows, start=1):
        for j in range(len(hs)):
            axes[i, j].imshow(np.clip(s["pred"][j].transpose(1, 2, 0), 0, 1))
        axes[i, 0].set_ylabel(n, fontsize=7)
    for a in axes.flat:
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle(
        f"episode {ref['episode']}, context ending at frame {ref['start']}, camera {ref['camera']}",
        fontsize=9,
    )
    return _save(fig, path)


def clouds_figure(results: dict[str, dict], path: Path) -> Path | None:
    """Predicted (decoded) against measured tactile clouds at a few rollout steps."""
    rows = [(n, r["clouds"]) for n, r in results.items() if r.get("clouds")]
    if not rows:
        return None
    plt = _plt()
    hs = rows[0][1]["horizons"]
    fig = plt.figure(figsize=(3 * len(hs), 2.8 * len(rows)))
    for i, (n, cl) in enumerate(rows):
        for j, h in enumerate(cl["horizons"]):
            ax = fig.add_subplot(len(rows), len(hs), i * len(hs) + j + 1, projection="3d")
            r, p = cl["real"][j], cl["pred"][j]
            ax.scatter(r[:, 0], r[:, 1], r[:, 2], s=4, c="k", label="measured")
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=4, c="tab:orange", label="predicted")
            ax.set_title(f"{n}: {cl['sensor']} +{h}", fontsize=7)
            ax.tick_params(labelsize=5)
    fig.axes[0].legend(fontsize=6)
    return _save(fig, path)
