"""Metrics of the paper's Tables I, II, IV and Fig. 4, as pure functions.

Images are float tensors (N, C, H, W) in [0, data_range]. Latents are compared in encoder
space. Backbone metrics (LPIPS, FID, FVD) take a feature extractor; the pretrained backbones
load only from local files (`resolve_weights`) and never download.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

logger = logging.getLogger(__name__)

# PSNR of identical images would be infinite: the MSE is floored at this value.
MSE_FLOOR = 1e-10


# Pixel / latent image metrics
def mae(pred: Tensor, target: Tensor) -> Tensor:
    """Mean absolute error per item: (N, ...) -> (N,)."""
    return (pred - target).abs().flatten(1).mean(dim=1)


def psnr(pred: Tensor, target: Tensor, data_range: float = 1.0) -> Tensor:
    """Peak signal-to-noise ratio in dB per item: (N, ...) -> (N,)."""
    mse = (pred - target).pow(2).flatten(1).mean(dim=1).clamp(min=MSE_FLOOR)
    return 10.0 * torch.log10(torch.as_tensor(data_range, dtype=mse.dtype) ** 2 / mse)


def _gaussian_1d(size: int, sigma: float, dtype: torch.dtype, device: torch.device) -> Tensor:
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


def ssim(
    pred: Tensor, target: Tensor, data_range: float = 1.0, window: int = 11, sigma: float = 1.5
) -> Tensor:
    """Structural similarity (Wang et al. 2004) per image: (N, C, H, W) -> (N,).

    Gaussian window of `window` pixels (sigma 1.5, applied as two 1-D passes), K1 = 0.01,
    K2 = 0.03, valid positions only, averaged over channels. Images smaller than the window
    use the largest odd window that fits.
    """
    if pred.shape != target.shape or pred.dim() != 4:
        raise ValueError(
            f"ssim needs two (N, C, H, W) tensors of one shape, got {pred.shape} / {target.shape}"
        )
    pred, target = pred.float(), target.float()
    n, c, h, w = pred.shape
    size = min(window, h, w)
    size = size if size % 2 == 1 else size - 1
    g = _gaussian_1d(size, sigma, pred.dtype, pred.device)
    kh, kw = g.view(1, 1, size, 1).expand(c, 1, size, 1), g.view(1, 1, 1, size).expand(c, 1, 1, size)

    def filt(x: Tensor) -> Tensor:
        return F.conv2d(F.conv2d(x, kh, groups=c), kw, groups=c)

    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mu_x, mu_y = filt(pred), filt(target)
    # Second moments of the images minus their global means (the variances do not change, and
    # float32 loses less to cancellation).
    xc = pred - pred.mean(dim=(2, 3), keepdim=True)
    yc = target - target.mean(dim=(2, 3), keepdim=True)
    mxc, myc = filt(xc), filt(yc)
    sxx = filt(xc * xc) - mxc**2
    syy = filt(yc * yc) - myc**2
    sxy = filt(xc * yc) - mxc * myc
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))
    return s.flatten(1).mean(dim=1)


def ssim_global(pred: Tensor, target: Tensor, data_range: float) -> Tensor:
    """SSIM with one window covering each map: (N, C, ...) -> (N,).

    For latent token grids (a view's pooled tokens as a (D, G, G) map), which are too small
    for an 11-pixel window: the means, variances and covariance are taken over the grid of
    each channel, then averaged over channels.
    """
    x, y = pred.flatten(2).double(), target.flatten(2).double()  # (N, C, L)
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mx, my = x.mean(-1), y.mean(-1)
    vx, vy = x.var(-1, unbiased=False), y.var(-1, unbiased=False)
    cxy = ((x - mx[..., None]) * (y - my[..., None])).mean(-1)
    s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
    return s.mean(dim=1).float()


def latent_maps(tokens: Tensor, n_views: int) -> Tensor:
    """Visual latents (N, S, D) with S = V * G * G -> per-view maps (N * V, D, G, G)."""
    n, s, d = tokens.shape
    per_view = s // n_views
    g = math.isqrt(per_view)
    if g * g * n_views != s:
        raise ValueError(f"{s} visual tokens are not {n_views} views of a square token grid")
    return tokens.reshape(n, n_views, g, g, d).permute(0, 1, 4, 2, 3).reshape(n * n_views, d, g, g)


def latent_image_metrics(pred: Tensor, target: Tensor, n_views: int, data_range: float) -> dict[str, Tensor]:
    """Latent-space L1 (= MAE), PSNR and SSIM per item of visual latents (N, S, D).

    `data_range` is the spread (max - min) of the true latents of the evaluated frames, the
    same for every checkpoint that shares an encoder. SSIM is `ssim_global` per view.
    """
    n = pred.shape[0]
    return {
        "l1": mae(pred, target),
        "psnr": psnr(pred, target, data_range),
        "ssim": ssim_global(latent_maps(pred, n_views), latent_maps(target, n_views), data_range)
        .view(n, n_views)
        .mean(dim=1),
    }


# Tactile
def chamfer(a: Tensor, b: Tensor) -> Tensor:
    """Symmetric Chamfer distance per item between clouds a (N, P, 3) and b (N, Q, 3).

    The mean Euclidean distance (not squared) from each point to the nearest point of the
    other cloud, summed over both directions; in the clouds' unit (mm).
    """
    d = torch.cdist(a.to(torch.float32), b.to(torch.float32))  # (N, P, Q)
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)


# Frechet distance (FID, FVD)
def gaussian_stats(features: Tensor | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance (unbiased) of features (N, D)."""
    x = np.asarray(features.detach().cpu().double() if isinstance(features, Tensor) else features, np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"Frechet statistics need at least 2 feature vectors (N, D), got {x.shape}")
    return x.mean(axis=0), np.cov(x, rowvar=False)


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray) -> float:
    """||mu1 - mu2||^2 + Tr(S1 + S2 - 2 (S1 S2)^(1/2)) (Heusel et al. 2017)."""
    from scipy import linalg

    mu1, mu2 = np.atleast_1d(mu1), np.atleast_1d(mu2)
    sigma1, sigma2 = np.atleast_2d(sigma1), np.atleast_2d(sigma2)
    diff = mu1 - mu2
    covmean = linalg.sqrtm(sigma1 @ sigma2)
    if not np.isfinite(covmean).all():
        offset = np.eye(sigma1.shape[0]) * 1e-6
        covmean = linalg.sqrtm((sigma1 + offset) @ (sigma2 + offset))
    covmean = np.real(covmean)
    return float(diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(covmean))


def frechet_from_features(a: Tensor, b: Tensor) -> float:
    return frechet_distance(*gaussian_stats(a), *gaussian_stats(b))


# Contact and slip (Table IV)
def binary_classification(true: Sequence[int] | np.ndarray, pred: Sequence[int] | np.ndarray) -> dict:
    """Accuracy, precision, recall, F1 (fractions) and counts of binary labels.

    Precision / recall / F1 are None where undefined (no predicted / no true positives).
    """
    t, p = np.asarray(true, dtype=bool).ravel(), np.asarray(pred, dtype=bool).ravel()
    if t.shape != p.shape:
        raise ValueError(f"labels and predictions differ in length: {t.shape} / {p.shape}")
    tp, fp = int((t & p).sum()), int((~t & p).sum())
    fn, tn = int((t & ~p).sum()), int((~t & ~p).sum())
    n = t.size
    precision = tp / (tp + fp) if tp + fp else None
    recall = tp / (tp + fn) if tp + fn else None
    f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else None
    return {
        "accuracy": (tp + tn) / n if n else None,
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "n": n,
        "positives": tp + fn,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": tn,
    }


def onsets(seq: Sequence[int] | np.ndarray) -> np.ndarray:
    """Indices i >= 1 where a binary sequence goes 0 -> 1."""
    s = np.asarray(seq, dtype=bool).ravel()
    return np.flatnonzero(s[1:] & ~s[:-1]) + 1


def offsets(seq: Sequence[int] | np.ndarray) -> np.ndarray:
    """Indices i >= 1 where a binary sequence goes 1 -> 0."""
    s = np.asarray(seq, dtype=bool).ravel()
    return np.flatnonzero(~s[1:] & s[:-1]) + 1


def event_errors(true_events: np.ndarray, pred_events: np.ndarray) -> tuple[list[int], int]:
    """|frame of the nearest predicted event - true event| for each true event, and the
    number of true events with no predicted event at all (in the same sequence)."""
    if len(true_events) == 0:
        return [], 0
    if len(pred_events) == 0:
        return [], len(true_events)
    pe = np.asarray(pred_events)
    return [int(np.abs(pe - e).min()) for e in true_events], 0


def transition_errors(
    true_seqs: Sequence[np.ndarray], pred_seqs: Sequence[np.ndarray], kind: str = "onset"
) -> dict:
    """Onset (0 -> 1) or offset (1 -> 0) error in frames over several sequences (episodes).

    Each true event is matched to the nearest predicted event of the same kind in its own
    sequence; `mean` is over matched events, `missed` counts true events in sequences where
    nothing of that kind was predicted.
    """
    find = {"onset": onsets, "offset": offsets}[kind]
    errors: list[int] = []
    missed = events = 0
    for t, p in zip(true_seqs, pred_seqs, strict=True):
        te = find(t)
        events += len(te)
        e, m = event_errors(te, find(p))
        errors += e
        missed += m
    return {
        "mean": float(np.mean(errors)) if errors else None,
        "events": events,
        "matched": len(errors),
        "missed": missed,
    }


CHANGE_KINDS = ("change", "onset", "release")


def contact_change_f1(
    previous: Sequence[int] | np.ndarray,
    true: Sequence[int] | np.ndarray,
    pred: Sequence[int] | np.ndarray,
    kind: str = "change",
) -> dict:
    """Classification of one-step contact *changes* (pure): per frame, whether contact differs
    from the last observed frame's, true (`true` != `previous`) against predicted (`pred` !=
    `previous`), scored as `binary_classification` on those events.

    `previous` (T,) is the contact of the last context frame, which the model saw; `true` and
    `pred` (T,) that of the frame it predicts. `kind`: "change" counts both directions,
    "onset" only 0 -> 1 (frames with `previous` 0), "release" only 1 -> 0. Copying the last
    contact (`pred = previous`) predicts no change, so its F1 is 0 wherever a change happens:
    this is the figure a contact head must raise above that of copying, not the plain F1, which
    copying already holds at about 1 - (changes / frames)."""
    if kind not in CHANGE_KINDS:
        raise ValueError(f"kind must be one of {CHANGE_KINDS}, got {kind!r}")
    prev, t, p = (np.asarray(x, dtype=bool).ravel() for x in (previous, true, pred))
    if not prev.shape == t.shape == p.shape:
        raise ValueError(
            f"previous, true and predicted contact differ in length: {prev.shape} / {t.shape} / {p.shape}"
        )
    true_event, pred_event = t != prev, p != prev
    if kind != "change":
        keep = ~prev if kind == "onset" else prev
        true_event, pred_event = true_event & keep, pred_event & keep
    return binary_classification(true_event, pred_event)


def phase_masks(contact: np.ndarray, window: int) -> dict[str, np.ndarray]:
    """Per-frame phases of one episode from its true contact labels (T,).

    `transition`: within `window` frames (|t - e| <= window) of a contact onset or offset;
    `free_space`: no contact and not a transition; `in_contact`: contact and not a transition.
    """
    c = np.asarray(contact, dtype=bool).ravel()
    t = np.arange(c.size)
    transition = np.zeros(c.size, dtype=bool)
    for e in np.concatenate([onsets(c), offsets(c)]):
        transition |= np.abs(t - e) <= window
    return {"free_space": ~c & ~transition, "transition": transition, "in_contact": c & ~transition}


# Pretrained backbones from local files
class WeightsMissing(FileNotFoundError):
    """A metric's backbone weights are not on this machine; the message says how to get them."""


@dataclass(frozen=True)
class WeightSpec:
    metric: str
    filename: str
    how_to_get: str


LPIPS_ALEX = WeightSpec(
    "LPIPS",
    "alexnet-owt-7be5be79.pth",
    "torchvision's AlexNet ImageNet weights, https://download.pytorch.org/models/alexnet-owt-7be5be79.pth",
)
FID_INCEPTION = WeightSpec(
    "FID",
    "inception_v3_google-0cc3c7bd.pth",
    "torchvision's Inception-v3 weights, https://download.pytorch.org/models/inception_v3_google-0cc3c7bd.pth",
)
FVD_I3D = WeightSpec(
    "FVD",
    "i3d_torchscript.pt",
    "the TorchScript I3D (Kinetics-400) used by StyleGAN-V's FVD, "
    "https://www.dropbox.com/s/ge9e5ujwgetktms/i3d_torchscript.pt",
)


def resolve_weights(spec: WeightSpec, path: str | Path | None) -> Path | None:
    """An explicit `path` (which must exist), else `<torch hub dir>/checkpoints/<filename>`
    when present, else None (the metric is skipped). Never downloads."""
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise WeightsMissing(
                f"{spec.metric} weights not found at {p}: expected {spec.filename}, {spec.how_to_get}"
            )
        return p
    cached = Path(torch.hub.get_dir()) / "checkpoints" / spec.filename
    return cached if cached.is_file() else None


def missing_reason(spec: WeightSpec) -> str:
    cache = Path(torch.hub.get_dir()) / "checkpoints" / spec.filename
    return (
        f"{spec.metric} skipped: {spec.filename} is neither given nor in the torch cache ({cache}); "
        f"download {spec.how_to_get} and pass its path"
    )


class LPIPSMetric:
    """LPIPS (Zhang et al. 2018) with the AlexNet backbone loaded from a local file.

    The `lpips` package ships its linear layers; its backbone would come from torchvision's
    download, so it is built random-initialised and then overwritten from `backbone` (a
    torchvision AlexNet state dict). Inputs in [0, 1].
    """

    def __init__(self, backbone: str | Path, device: str | torch.device = "cpu"):
        import lpips
        import torchvision

        alex = torchvision.models.alexnet(weights=None)
        state = torch.load(str(backbone), map_location="cpu", weights_only=True)
        try:
            alex.load_state_dict(state)
        except RuntimeError as e:
            raise ValueError(f"{backbone} is not a torchvision AlexNet state dict: {e}") from None
        with warnings.catch_warnings():  # lpips passes torchvision's deprecated `pretrained=False`
            warnings.simplefilter("ignore", UserWarning)
            self.model = lpips.LPIPS(net="alex", pretrained=True, pnet_rand=True, verbose=False)
        for k in range(1, self.model.net.N_slices + 1):
            for name, module in getattr(self.model.net, f"slice{k}").named_children():
                module.load_state_dict(alex.features[int(name)].state_dict())
        self.model.eval().to(device)
        for p in self.model.parameters():
            p.requires_grad_(False)

    # AlexNet's five stages need about 64 pixels; smaller frames are upsampled to this short side.
    MIN_SIDE = 64

    @torch.no_grad()
    def __call__(self, pred: Tensor, target: Tensor) -> Tensor:
        dev = next(self.model.parameters()).device
        h, w = pred.shape[-2:]
        if min(h, w) < self.MIN_SIDE:
            size = (round(h * self.MIN_SIDE / min(h, w)), round(w * self.MIN_SIDE / min(h, w)))
            pred, target = (
                F.interpolate(x, size=size, mode="bilinear", align_corners=False) for x in (pred, target)
            )
        return self.model(pred.to(dev) * 2 - 1, target.to(dev) * 2 - 1).flatten().cpu()


class InceptionFeatures:
    """2048-d pool features of torchvision's Inception-v3 from a local weight file.

    These are torchvision's ImageNet weights, not the TensorFlow FID Inception: FID values
    compare checkpoints with each other, not with numbers published with the TF network.
    """

    def __init__(self, weights: str | Path, device: str | torch.device = "cpu"):
        import torchvision

        net = torchvision.models.inception_v3(weights=None, aux_logits=True, init_weights=False)
        net.load_state_dict(torch.load(str(weights), map_location="cpu", weights_only=True))
        net.fc = torch.nn.Identity()
        self.net = net.eval().to(device)
        self.mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
        self.std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)

    @torch.no_grad()
    def __call__(self, images: Tensor) -> Tensor:
        x = F.interpolate(images, size=(299, 299), mode="bilinear", align_corners=False)
        x = (x - self.mean) / self.std
        dev = next(self.net.parameters()).device
        return self.net(x.to(dev)).cpu()


class I3DFeatures:
    """FVD features of a TorchScript I3D (StyleGAN-V's `i3d_torchscript.pt`): clips
    (N, T, 3, H, W) in [0, 1] -> (N, 400)."""

    def __init__(self, weights: str | Path, device: str | torch.device = "cpu"):
        self.net = torch.jit.load(str(weights), map_location=device).eval()
        self.device = device

    @torch.no_grad()
    def __call__(self, clips: Tensor) -> Tensor:
        x = clips.permute(0, 2, 1, 3, 4) * 2 - 1  # (N, 3, T, H, W) in [-1, 1]
        return self.net(x.to(self.device), rescale=False, resize=True, return_features=True).cpu()


def frechet_metric(
    extractor: Callable[[Tensor], Tensor], pred: Tensor, target: Tensor, batch: int = 32
) -> float:
    """FID / FVD: the Frechet distance between extractor features of `pred` and `target`."""

    def feats(x: Tensor) -> Tensor:
        return torch.cat([extractor(x[i : i + batch]) for i in range(0, x.shape[0], batch)])

    return frechet_from_features(feats(pred), feats(target))
