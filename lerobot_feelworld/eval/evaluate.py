"""Evaluation of one checkpoint on a set of episodes: predictions, then every metric.

Two passes over each episode, both from ground-truth context windows of C = n_context frames:

- one step: for every frame t >= C, the prediction of frame t from frames t-C..t-1 (contact,
  slip and the gated contribution of touch to vision are read from this pass; Table IV,
  Fig. 5);
- rollout: from context windows starting every `stride` frames, an open-loop rollout of
  up to max(horizons) steps fed with the model's own predictions (`FeelWorldModel.rollout`);
  step h predicts frame t0 + C + h - 1 (Fig. 4, Tables I and II at `table_horizon`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as TF
from torch import Tensor

from lerobot_feelworld import features as F
from lerobot_feelworld.eval import metrics as M
from lerobot_feelworld.eval.probes import GatedContribution
from lerobot_feelworld.world_model.model import Frames

logger = logging.getLogger(__name__)

# Frames within this many frames of a true contact onset or offset form the "contact
# transition" phase of Table II (|t - event| <= window, at the dataset's rate).
TRANSITION_WINDOW = 2
DEFAULT_HORIZONS = (1, 5, 10, 20, 40, 80)
# FVD clips: the first this many rollout steps of each window.
FVD_CLIP = 16
# Quality gates before any closed loop (`quality_gates`), each beside its baseline: held-out
# latent L1 below copying the last context frame at every one of these horizons, the one-step
# contact change F1 above copying the last contact's (`contact_gate`), and the ranking probe's
# Spearman (model cost against the twin's true latent cost) at least this.
# The latent gate's horizons are 1..GATE_HORIZON: the planner's horizon H (`cem_horizon`, 6 in the
# paper), the steps its cost is read over (`feelworld-eval --gate-horizon`).
GATE_HORIZON = 6
GATE_SPEARMAN = 0.6
# Action sensitivity (ContactWorld's diagnostic): the model's latent error under counterfactual
# actions (the last command held, another window's actions) at least this many times its error
# under the true ones, and the spread of its predictions across the planner's candidates at
# least this share of the true spread (the ranking probe's `spread_ratio`).
GATE_ERROR_RATIO = 1.5
GATE_SPREAD_RATIO = 0.5
SENSITIVITY_HORIZON = 6  # steps of each counterfactual rollout: the planner's horizon H


class EvalInputError(ValueError):
    """Bad input found before a long run starts; the message says what to change."""


@dataclass
class Settings:
    horizons: tuple[int, ...] = DEFAULT_HORIZONS
    table_horizon: int = 10
    transition_window: int = TRANSITION_WINDOW
    stride: int = 1
    batch_size: int = 16
    device: str = "cpu"
    # Rollout steps of the action-sensitivity pass (`action_sensitivity`), cut to what the
    # episodes hold.
    sensitivity_horizon: int = SENSITIVITY_HORIZON


@dataclass
class Backbones:
    """Pretrained feature extractors, None where the weights are absent (metric skipped)."""

    lpips: Any = None
    fid: Any = None
    fvd: Any = None
    skipped: dict[str, str] = field(default_factory=dict)


@dataclass
class Episode:
    """Raw frames of one episode, read once and shared by every checkpoint."""

    index: int
    raw: dict[str, Tensor]  # key -> (T, ...)
    contact: np.ndarray | None  # (T,)
    slip: np.ndarray | None  # (T,)

    @property
    def length(self) -> int:
        return int(self.raw[F.STATE_KEY].shape[0])


class OnRawLatents(torch.nn.Module):
    """A decoder of the encoders' latents, fed the world model's normalised latents."""

    def __init__(self, decoder: torch.nn.Module, to_raw):
        super().__init__()
        self.decoder = decoder
        self.to_raw = to_raw
        self.image_hw = getattr(decoder, "image_hw", None)

    def forward(self, latent: Tensor, *args) -> Tensor:
        return self.decoder(self.to_raw(latent), *args)


def table_horizon(settings: Settings) -> int:
    """`table_horizon` if evaluated, else the largest evaluated horizon below it, else the smallest."""
    hs = sorted(settings.horizons)
    below = [h for h in hs if h <= settings.table_horizon]
    return below[-1] if below else hs[0]


# Checks before the run
def check_compatible(policy, ds_features: dict, name: str, dataset: str) -> None:
    """The checkpoint's cameras and tactile sensors must be in the dataset."""
    keys = set(ds_features)
    cams = [k for k in policy.camera_keys if k not in keys]
    if cams and F.VISUAL_LATENT_KEY not in keys:
        have = sorted(k for k in keys if k.startswith(F.IMAGE_PREFIX))
        raise EvalInputError(
            f"checkpoint {name} reads cameras {[F.camera_of(k) for k in policy.camera_keys]}, "
            f"but dataset {dataset} has {[F.camera_of(k) for k in have]} (missing {[F.camera_of(k) for k in cams]})"
        )
    missing = [
        s for s in policy.sensors if F.tactile_key(s) not in keys and F.tactile_latent_key(s) not in keys
    ]
    if missing:
        have = sorted(F.sensor_of(k) for k in keys if F.is_tactile_key(k))
        raise EvalInputError(
            f"checkpoint {name} reads tactile sensors {list(policy.sensors)}, but dataset {dataset} has "
            f"{have} (missing {missing})"
        )
    for s in policy.sensors:
        key = F.tactile_key(s)
        if key in ds_features and key in policy.config.input_features:
            want = tuple(policy.config.input_features[key].shape)
            got = tuple(ds_features[key]["shape"])
            if want != got:
                raise EvalInputError(
                    f"checkpoint {name} expects '{key}' of shape {want}, dataset {dataset} has {got}"
                )


def check_horizons(settings: Settings, n_context: int, lengths: dict[int, int], name: str) -> None:
    longest = max(lengths.values())
    h_max = max(settings.horizons)
    if n_context + h_max > longest:
        raise EvalInputError(
            f"--horizons up to {h_max} need episodes of at least n_context + {h_max} = {n_context + h_max} "
            f"frames for checkpoint {name}; the longest selected episode has {longest} "
            f"(episodes {sorted(lengths)}): use horizons up to {max(longest - n_context, 0)}"
        )
    if settings.table_horizon < 1 or min(settings.horizons) < 1:
        raise EvalInputError(f"horizons must be >= 1, got {sorted(settings.horizons)}")


def probe_rollout(policy, horizon: int) -> None:
    """Run one random rollout of `horizon` steps, so a model that cannot roll out that far
    fails before the run, not midway through it."""
    world = policy.world
    c = world.n_context
    p = next(world.model.parameters())
    n_tok, d_v = world.visual_shape
    m = len(world.sensors)
    frames = Frames(
        visual=p.new_zeros(1, c, n_tok, d_v),
        tactile=p.new_zeros(1, c, m, world.tactile_dim) if m else None,
        state=p.new_zeros(1, c, world.state_dim),
        contact=p.new_zeros(1, c),
    )
    a = world.action_dim
    try:
        with torch.no_grad():
            world.rollout(frames, p.new_zeros(1, c - 1, a), p.new_zeros(1, horizon, a))
    except ValueError as e:
        raise EvalInputError(f"the model cannot roll out {horizon} steps: {e}") from None


# Preparing one episode for one checkpoint
def episode_frames(policy, pre, ep: Episode, device: str, chunk: int = 32) -> tuple[Frames, Tensor]:
    """Normalised, encoded frames (1, T) and normalised actions (1, T, A)."""
    world = policy.world
    keys = [*world.camera_keys, F.STATE_KEY, F.ACTION_KEY, *(F.tactile_key(s) for s in world.sensors)]
    keys += [k for k in (F.CONTACT_KEY, F.SLIP_KEY, F.VISUAL_LATENT_KEY) if k in ep.raw]
    keys += [F.tactile_latent_key(s) for s in world.sensors if F.tactile_latent_key(s) in ep.raw]
    parts, actions = [], []
    t = ep.length
    for s in range(0, t, chunk):
        batch = {k: ep.raw[k][s : s + chunk] for k in keys if k in ep.raw}
        for k in F.LABEL_KEYS:
            if k in batch:
                batch[k] = batch[k].reshape(-1, 1)
        batch = pre(batch)  # the pre-processor moves to the device the checkpoint was trained on
        batch = {k: v.to(device).unsqueeze(0) if isinstance(v, Tensor) else v for k, v in batch.items()}
        actions.append(batch[F.ACTION_KEY][0])
        parts.append(world.encode(batch))
    frames = Frames.cat(parts)
    frames = Frames(
        visual=frames.visual.to(device).float(),
        tactile=None if frames.tactile is None else frames.tactile.to(device).float(),
        state=frames.state.to(device).float(),
        contact=None if frames.contact is None else frames.contact.to(device).float().reshape(1, t),
    )
    return frames, torch.cat(actions).unsqueeze(0).float()


def windows(
    frames: Frames, actions: Tensor, starts: list[int], c: int, h: int
) -> tuple[Frames, Tensor, Tensor]:
    """Context windows starting at `starts`: frames (B, C), past actions (B, C-1), plan (B, h)."""
    idx = torch.tensor(starts)[:, None] + torch.arange(c)[None]  # (B, C)

    def take(x: Tensor | None) -> Tensor | None:
        return None if x is None else x[0][idx]

    ctx = Frames(take(frames.visual), take(frames.tactile), take(frames.state), take(frames.contact))
    aidx = torch.tensor(starts)[:, None] + torch.arange(c - 1 + h)[None]
    acts = actions[0][aidx]
    return ctx, acts[:, : c - 1], acts[:, c - 1 :]


def _images(ep: Episode, key: str, idx: list[int] | Tensor, hw: tuple[int, int]) -> Tensor:
    img = ep.raw[key][idx].float()
    if img.max() > 1.5:  # uint8 frames
        img = img / 255.0
    if tuple(img.shape[-2:]) != tuple(hw):
        img = TF.interpolate(img, size=hw, mode="bilinear", antialias=True, align_corners=False)
    return img.clamp(0, 1)


class Collector:
    """Per-item metric values with the episode and target frame they belong to."""

    def __init__(self):
        self.values: dict[tuple[int, str], list[float]] = {}
        self.where: dict[tuple[int, str], list[tuple[int, int]]] = {}

    def add(self, h: int, name: str, vals: Tensor, episode: int, frames: list[int]) -> None:
        v = vals.detach().float().cpu().flatten().tolist()
        self.values.setdefault((h, name), []).extend(v)
        self.where.setdefault((h, name), []).extend((episode, f) for f in frames)

    def mean(self, h: int, name: str, mask_fn=None) -> float | None:
        vals = self.values.get((h, name))
        if not vals:
            return None
        if mask_fn is None:
            return float(np.mean(vals))
        keep = [v for v, w in zip(vals, self.where[(h, name)], strict=True) if mask_fn(*w)]
        return float(np.mean(keep)) if keep else None

    def names(self, h: int) -> list[str]:
        return sorted({n for hh, n in self.values if hh == h})


def evaluate_checkpoint(
    policy,
    pre,
    name: str,
    episodes: list[Episode],
    settings: Settings,
    backbones: Backbones,
    visual_decoder: tuple | None,
    tactile_decoder: tuple | None,
    progress: bool = True,
) -> dict[str, Any]:
    """Every metric of one checkpoint. `visual_decoder` / `tactile_decoder` are
    (module, reason-or-None) pairs, already checked against this checkpoint's encoders."""
    from tqdm import tqdm

    cfg = policy.config
    world = policy.world
    model = world.model
    c = cfg.n_context
    dev = settings.device
    n_views = len(policy.camera_keys)
    h_max = max(settings.horizons)
    h_tab = table_horizon(settings)
    has_contact_head = model.use_hierarchical or model.use_visual_contact
    has_tactile = model.use_tactile
    skipped: dict[str, str] = {}
    if not has_contact_head:
        skipped["contact"] = (
            f"no contact head (ablation={cfg.ablation!r}, trained without contact labels); the visual-only "
            "contact-onset error of Table II needs a contact head on visual tokens"
        )
    if not model.use_hierarchical:
        skipped["slip"] = f"no slip head (ablation={cfg.ablation!r})"
    labels = episodes[0].contact is not None
    slip_labels = episodes[0].slip is not None
    if not labels:
        skipped["contact"] = "the dataset has no 'observation.contact' labels"
        skipped["phases"] = (
            "the dataset has no contact labels, so free space and contact transitions are unknown"
        )
    if not slip_labels and "slip" not in skipped:
        skipped["slip"] = "the dataset has no 'observation.slip' labels"
    if not has_tactile:
        skipped["tactile"] = f"no tactile input or prediction (ablation={cfg.ablation!r})"
    vdec = visual_decoder[0] if visual_decoder else None
    tdec = tactile_decoder[0] if tactile_decoder and has_tactile else None
    # Decoders were trained on the encoders' own latents: predictions go back to that scale.
    if vdec is not None and world.norm is not None:
        vdec = OnRawLatents(vdec, world.norm.raw_visual)
    if tdec is not None and world.norm is not None:
        tdec = OnRawLatents(tdec, world.norm.raw_tactile)
    if vdec is None:
        skipped["pixel"] = visual_decoder[1] if visual_decoder else "no --decoder given"
    if tdec is None and has_tactile:
        skipped["chamfer"] = tactile_decoder[1] if tactile_decoder else "no --tactile-decoder given"
    probe = GatedContribution(model.dynamics, n_views)
    if not probe.available:
        skipped["gate_contribution"] = f"no touch-to-vision cross-attention (ablation={cfg.ablation!r})"

    col = Collector()
    one_step: dict[int, dict[str, np.ndarray]] = {}
    fid_pred: list[Tensor] = []
    fid_real: list[Tensor] = []
    fvd_pred: list[Tensor] = []
    fvd_real: list[Tensor] = []
    strip: dict[str, Any] = {}
    clouds: dict[str, Any] = {}
    dec_hw = tuple(vdec.image_hw) if vdec is not None else None

    # Data range of the true visual latents (latent PSNR / SSIM), over all evaluated frames.
    cache: dict[int, tuple[Frames, Tensor]] = {}
    lo, hi = float("inf"), float("-inf")
    for ep in tqdm(episodes, desc=f"{name}: encode", disable=not progress):
        cache[ep.index] = episode_frames(policy, pre, ep, dev)
        v = cache[ep.index][0].visual
        lo, hi = min(lo, float(v.min())), max(hi, float(v.max()))
    data_range = max(hi - lo, 1e-8)

    with torch.no_grad(), probe:
        for ep in tqdm(episodes, desc=f"{name}: one-step", disable=not progress):
            frames, actions = cache[ep.index]
            t = ep.length
            starts = list(range(0, t - c))
            out = {k: [] for k in ("contact", "slip", "gate_in", "contrib")}
            for i in range(0, len(starts), settings.batch_size):
                st = starts[i : i + settings.batch_size]
                ctx, past, plan = windows(frames, actions, st, c, 1)
                pred = world.rollout(ctx, past, plan)
                if pred.contact_logit is not None:
                    out["contact"].append(torch.sigmoid(pred.contact_logit[:, 0]).cpu())
                if pred.slip_logit is not None:
                    out["slip"].append(torch.sigmoid(pred.slip_logit[:, 0]).cpu())
                if probe.available:
                    out["contrib"].append(probe.last()[:, -1].cpu())  # (B, V): the imagined step
                if ctx.contact is not None:
                    out["gate_in"].append(ctx.contact[:, -1].cpu())
            one_step[ep.index] = {
                "frames": np.arange(c, t),
                **{k: torch.cat(v).numpy() for k, v in out.items() if v},
            }

        for ep in tqdm(episodes, desc=f"{name}: rollouts", disable=not progress):
            frames, actions = cache[ep.index]
            t = ep.length
            groups: dict[int, list[int]] = {}
            for t0 in range(0, t - c, settings.stride):
                groups.setdefault(min(h_max, t - c - t0), []).append(t0)
            for length, st_all in sorted(groups.items(), reverse=True):
                hs = [h for h in settings.horizons if h <= length]
                for i in range(0, len(st_all), settings.batch_size):
                    st = st_all[i : i + settings.batch_size]
                    ctx, past, plan = windows(frames, actions, st, c, length)
                    pred = world.rollout(ctx, past, plan)
                    _rollout_metrics(
                        col,
                        pred,
                        frames,
                        ep,
                        st,
                        hs,
                        c,
                        n_views,
                        data_range,
                        policy,
                        vdec,
                        tdec,
                        backbones,
                        dec_hw,
                        h_tab,
                    )
                    if vdec is not None and backbones.fid is not None and h_tab in hs:
                        tgt = [s + c + h_tab - 1 for s in st]
                        fid_pred.append(_decode(vdec, pred.visual[:, h_tab - 1], n_views))
                        fid_real.append(torch.cat([_images(ep, k, tgt, dec_hw) for k in policy.camera_keys]))
                    if vdec is not None and backbones.fvd is not None and length >= min(FVD_CLIP, h_max):
                        k_clip = min(FVD_CLIP, h_max)
                        for v, key in enumerate(policy.camera_keys):
                            vid = torch.stack(
                                [_decode_view(vdec, pred.visual[:, k], v, n_views) for k in range(k_clip)], 1
                            )
                            real = torch.stack(
                                [_images(ep, key, [s + c + k for s in st], dec_hw) for k in range(k_clip)], 1
                            )
                            fvd_pred.append(vid)
                            fvd_real.append(real)
                    if not strip and length == h_max:
                        strip.update(_strip(pred, ep, st[0], hs, c, policy, vdec, dec_hw, n_views))
                    if not clouds and tdec is not None and length == h_max:
                        clouds.update(_clouds(pred, ep, st[0], hs, c, policy, tdec))

    result: dict[str, Any] = {"skipped": skipped, "latent_data_range": data_range}
    # Does the model follow the actions: its error under counterfactual actions.
    sens = action_sensitivity(world, cache, episodes, c, settings)
    if isinstance(sens, str):
        skipped["action_sensitivity"] = sens
    else:
        result["action_sensitivity"] = sens

    # Fig. 4: every metric against the horizon
    result["horizons"] = {
        str(h): {n: col.mean(h, n) for n in col.names(h)}
        | {"windows": len(col.values.get((h, "latent_l1"), []))}
        for h in sorted(settings.horizons)
    }
    # Table I at the table horizon
    tab = dict(result["horizons"].get(str(h_tab), {}))
    if fid_pred:
        tab["fid"] = M.frechet_metric(backbones.fid, torch.cat(fid_pred), torch.cat(fid_real))
    if fvd_pred:
        tab["fvd"] = M.frechet_metric(backbones.fvd, torch.cat(fvd_pred), torch.cat(fvd_real))
    result["table1"] = {"horizon": h_tab, **tab}

    # Table IV: contact and slip from the one-step pass
    eps = [one_step[e.index] for e in episodes]
    if "contact" not in skipped:
        true = [e.contact[c:] for e in episodes]
        pred = [(o["contact"] >= cfg.gate_threshold).astype(int) for o in eps]
        result["contact"] = {
            **M.binary_classification(np.concatenate(true), np.concatenate(pred)),
            "onset_error_frames": M.transition_errors(true, pred, "onset"),
            "offset_error_frames": M.transition_errors(true, pred, "offset"),
            **contact_baselines(episodes, pred, c),
        }
    if "slip" not in skipped:
        true = [e.slip[c:] for e in episodes]
        pred = [(o["slip"] >= cfg.gate_threshold).astype(int) for o in eps]
        result["slip"] = {
            **M.binary_classification(np.concatenate(true), np.concatenate(pred)),
            "onset_error_frames": M.transition_errors(true, pred, "onset"),
        }

    # Table II: phases at the table horizon
    if "phases" not in skipped:
        phase = {e.index: M.phase_masks(e.contact, settings.transition_window) for e in episodes}
        rows = {}
        for ph in ("free_space", "transition", "in_contact"):

            def in_phase(e, f, ph=ph):
                return bool(phase[e][ph][f])

            rows[ph] = {
                n: col.mean(h_tab, n, in_phase)
                for n in ("lpips", "latent_l1", "pixel_psnr", "pixel_mae")
                if (h_tab, n) in col.values
            }
            where = col.where.get((h_tab, "latent_l1"), [])
            rows[ph]["predictions"] = int(sum(in_phase(e, f) for e, f in where))
        if "contact" in result:
            rows["transition"]["contact_onset_error_frames"] = result["contact"]["onset_error_frames"]["mean"]
        result["table2"] = {"horizon": h_tab, "transition_window": settings.transition_window, **rows}

    # Fig. 5: per-episode timelines
    result["timelines"] = {
        str(e.index): {
            "frame": o["frames"].tolist(),
            "contact_true": None if e.contact is None else e.contact[c:].tolist(),
            "slip_true": None if e.slip is None else e.slip[c:].tolist(),
            "contact_pred": o["contact"].tolist() if "contact" in o else None,
            "slip_pred": o["slip"].tolist() if "slip" in o else None,
            "gate_input": o["gate_in"].tolist() if "gate_in" in o else None,
            "gate_contribution": o["contrib"].tolist() if "contrib" in o else None,
        }
        for e, o in zip(episodes, eps, strict=True)
    }
    if probe.available:
        contrib = np.concatenate([o["contrib"] for o in eps])
        gate = np.concatenate([e.contact[c - 1 : -1] for e in episodes]) if labels else None
        per_view = {}
        for v, key in enumerate(policy.camera_keys):
            entry = {"mean": float(contrib[:, v].mean())}
            if gate is not None:
                entry["mean_in_contact"] = (
                    float(contrib[gate > 0.5, v].mean()) if (gate > 0.5).any() else None
                )
                entry["mean_free_space"] = (
                    float(contrib[gate < 0.5, v].mean()) if (gate < 0.5).any() else None
                )
            per_view[F.camera_of(key)] = entry
        result["gate_contribution"] = per_view
    result["strip"] = strip
    result["clouds"] = clouds
    return result


def contact_baselines(episodes: list[Episode], pred: list[np.ndarray], c: int) -> dict[str, Any]:
    """The one-step contact figures beside the baseline of copying the last contact.

    `pred[i]` (T_i - C,) is the thresholded one-step prediction of frames C.. of episode i, each
    from a window whose last frame (t - 1) carries the true contact c_{t-1}. Copy-last-contact
    predicts c_t = c_{t-1}. Its plain F1 is high by construction (contact changes at one or two
    frames per episode), so the figure that tells a contact head from a copy is the change F1
    (`metrics.contact_change_f1`: predicted changes from c_{t-1} against true ones, at the exact
    frame), where copying scores 0 wherever a change happens; onset (0 -> 1) and release (1 -> 0)
    are also given apart."""
    prev = np.concatenate([e.contact[c - 1 : -1] for e in episodes])
    true = np.concatenate([e.contact[c:] for e in episodes])
    model = np.concatenate(pred)
    copy = M.binary_classification(true, prev)
    out: dict[str, Any] = {
        "copy_last_f1": copy["f1"],
        "copy_last": copy,
        "changes": int((true != prev).sum()),
    }
    for kind in M.CHANGE_KINDS:
        ours = M.contact_change_f1(prev, true, model, kind)
        base = M.contact_change_f1(prev, true, prev, kind)
        out[f"{kind}_f1"], out[f"{kind}_copy_last_f1"] = ours["f1"], base["f1"]
        out[kind] = ours
    return out


COUNTERFACTUALS = ("true", "hold", "mean_action", "shuffled")


def counterfactual_plans(plan: Tensor, past: Tensor, partner_plan: Tensor) -> dict[str, Tensor]:
    """The plans (B, H, A, normalised) a sensitivity rollout is fed instead of the true `plan`:
    `hold`, the last executed command held over the horizon (no commanded motion: this arm's
    actions are absolute targets, so "zero actions" in the sense of delta actions is this);
    `mean_action`, the normalised zero (the dataset's mean command); `shuffled`, the actions of
    another window (`partner_plan`)."""
    return {
        "true": plan,
        "hold": past[:, -1:].expand_as(plan),
        "mean_action": torch.zeros_like(plan),
        "shuffled": partner_plan,
    }


@torch.no_grad()
def action_sensitivity(
    world, cache: dict[int, tuple[Frames, Tensor]], episodes: list[Episode], c: int, settings: Settings
) -> dict[str, Any] | str:
    """Does the model follow the actions? From ground-truth context windows, open-loop rollouts
    of H = `settings.sensitivity_horizon` steps (cut to what the episodes hold) fed the true
    actions and each `counterfactual_plans` one; for each, the visual latent L1 against the true
    frames, averaged over the H steps and the windows. A model that extrapolates the context and
    ignores the actions has the same error under all of them (ratios 1).

    The shuffled plan of window i is that of window (i + n // 2) mod n in episode order: half the
    evaluated windows away, another episode where there are several (neighbouring windows of one
    episode hold nearly the same actions). Returns the errors, their ratios to the true one and
    `ratio` = min(hold, shuffled) / true (the gate's figure), or why it was not measured."""
    longest = max(ep.length for ep in episodes)
    h = min(settings.sensitivity_horizon, longest - c)
    if h < 1:
        return f"no episode holds n_context + 1 = {c + 1} frames"
    if c < 2:
        return "n_context 1 has no executed action to hold"
    items = [(ep.index, t0) for ep in episodes for t0 in range(0, ep.length - c - h + 1, settings.stride)]
    if len(items) < 2:
        return f"one window of {c + h} frames: nothing to shuffle its actions with"
    plans = torch.stack([cache[e][1][0, t0 + c - 1 : t0 + c - 1 + h] for e, t0 in items])  # (n, H, A)
    n = len(items)
    partner = [(i + n // 2) % n for i in range(n)]
    err = {k: 0.0 for k in COUNTERFACTUALS}
    i = 0
    for ep in episodes:
        frames, actions = cache[ep.index]
        starts = [t0 for e, t0 in items if e == ep.index]
        for b in range(0, len(starts), settings.batch_size):
            st = starts[b : b + settings.batch_size]
            ctx, past, plan = windows(frames, actions, st, c, h)
            tgt = torch.tensor(st)[:, None] + c + torch.arange(h)[None]  # (B, H) frames predicted
            true_v = frames.visual[0][tgt]  # (B, H, S, D)
            partner_plan = plans[[partner[i + j] for j in range(len(st))]].to(plan)
            for name, p in counterfactual_plans(plan, past, partner_plan).items():
                pred = world.rollout(ctx, past, p)
                err[name] += float((pred.visual.float() - true_v).abs().mean(dim=(1, 2, 3)).sum())
            i += len(st)
    err = {k: v / n for k, v in err.items()}
    true = err["true"]

    def ratio(x: float) -> float:
        return x / true if true > 0 else float("inf")

    return {
        "horizon": h,
        "windows": n,
        "latent_l1": err,
        "ratio_to_true": {k: ratio(v) for k, v in err.items() if k != "true"},
        "ratio": ratio(min(err["hold"], err["shuffled"])),
    }


def _decode_view(vdec, visual: Tensor, v: int, n_views: int) -> Tensor:
    """visual (B, S, D) -> decoded images of view v (B, 3, H, W)."""
    per = visual.shape[1] // n_views
    tokens = visual[:, v * per : (v + 1) * per]
    view = torch.full((tokens.shape[0],), v, dtype=torch.long, device=tokens.device)
    return vdec(tokens.to(next(vdec.parameters()).device), view.to(next(vdec.parameters()).device)).cpu()


def _decode(vdec, visual: Tensor, n_views: int) -> Tensor:
    """(B, S, D) -> (V * B, 3, H, W), views in camera order."""
    return torch.cat([_decode_view(vdec, visual, v, n_views) for v in range(n_views)])


def contact_gate(result: dict[str, Any]) -> dict[str, Any]:
    """Contact change F1 above copy-last-contact's, and the plain F1 not below copy-last's.

    The second condition keeps a head that flips its contact at every frame from passing on one
    lucky change: copying loses nothing outside the changes, so a head that beats it at the
    changes and gives nothing back elsewhere holds both."""
    con = result.get("contact") or {}
    ours, base = con.get("change_f1"), con.get("change_copy_last_f1")
    f1, f1_copy = con.get("f1"), con.get("copy_last_f1")
    gate: dict[str, Any] = {
        "pass": None,
        "change_f1": ours,
        "change_copy_last_f1": base,
        "f1": f1,
        "copy_last_f1": f1_copy,
        "changes": con.get("changes"),
    }
    if not con:
        gate["why"] = result.get("skipped", {}).get("contact", "not measured")
    elif base is None or ours is None:
        gate["why"] = "no contact change in the evaluated frames: nothing to tell a contact head from a copy"
    else:
        gate["pass"] = bool(ours > base and (f1 or 0.0) >= (f1_copy or 0.0))
    return gate


def ranking_gate(ranking: dict[str, Any] | None) -> dict[str, Any]:
    """The ranking probe's mean Spearman (model cost against the twin's true latent cost) at least
    `GATE_SPEARMAN`, from a probe that saw what the planner sees: candidates from every CEM
    iteration and the twin rendered at the training frames' size (`feelworld-ranking-probe`
    records both; a report without them, from an older probe, is not measured). The goal the
    probe aimed at (the schedule, or goal_ahead) is carried beside it."""
    rho = None
    if ranking is not None:
        rho = ((ranking.get("overall") or {}).get("spearman") or {}).get("mean")
    rank: dict[str, Any] = {
        "pass": None if rho is None else bool(rho >= GATE_SPEARMAN),
        "spearman": rho,
        "threshold": GATE_SPEARMAN,
    }
    if ranking is None:
        rank["why"] = "no --ranking-report given (feelworld-ranking-probe measures it in the twin)"
        return rank
    if rho is None:
        rank["why"] = "the ranking report has no overall Spearman"
        return rank
    overall = ranking.get("overall") or {}
    rank |= {
        "spearman_last_iteration": (overall.get("spearman_last_iteration") or {}).get("mean"),
        "states": ranking.get("states"),
        "task": ranking.get("task"),
        "iterations": ranking.get("iterations"),
        "goal": ranking.get("goal"),
        "image_hw": ranking.get("image_hw"),
        "image_hw_source": ranking.get("image_hw_source"),
    }
    stale = []
    if ranking.get("iterations") != "all":
        stale.append("its candidates are not from every CEM iteration")
    if not ranking.get("image_hw_source"):
        stale.append("it does not say the twin rendered at the training frames' size")
    if stale:
        rank["pass"] = None
        rank["why"] = (
            "the probe did not see what the planner sees ("
            + "; ".join(stale)
            + "): rerun feelworld-ranking-probe"
        )
    return rank


def sensitivity_gate(result: dict[str, Any], ranking: dict[str, Any] | None) -> dict[str, Any]:
    """The model's error under the last command held or another window's actions at least
    `GATE_ERROR_RATIO` times its error under the true actions (`action_sensitivity`, on the
    evaluated episodes), and its predictions' spread across the planner's candidates at least
    `GATE_SPREAD_RATIO` of the twin's true spread (the ranking probe's mean `spread_ratio`).
    Fails if either part fails; not measured if either part is missing and none fails."""
    sens = result.get("action_sensitivity")
    spread = None
    if ranking is not None:
        spread = ((ranking.get("overall") or {}).get("spread_ratio") or {}).get("mean")
    error_ratio = None if sens is None else sens["ratio"]
    parts = {
        "error": None if error_ratio is None else bool(error_ratio >= GATE_ERROR_RATIO),
        "spread": None if spread is None else bool(spread >= GATE_SPREAD_RATIO),
    }
    gate: dict[str, Any] = {
        "pass": False if False in parts.values() else (None if None in parts.values() else True),
        "parts": parts,
        "error_ratio": error_ratio,
        "error_threshold": GATE_ERROR_RATIO,
        "latent_l1": None if sens is None else sens["latent_l1"],
        "horizon": None if sens is None else sens["horizon"],
        "spread_ratio": spread,
        "spread_threshold": GATE_SPREAD_RATIO,
    }
    why = []
    if sens is None:
        why.append(
            result.get("skipped", {}).get(
                "action_sensitivity", "the errors under other actions were not measured"
            )
        )
    if spread is None:
        why.append(
            "no --ranking-report given (feelworld-ranking-probe measures the spread in the twin)"
            if ranking is None
            else "the ranking report has no spread_ratio (made by an older probe)"
        )
    if why:
        gate["why"] = "; ".join(why)
    return gate


def quality_gates(
    result: dict[str, Any], ranking: dict[str, Any] | None = None, gate_horizon: int = GATE_HORIZON
) -> dict[str, Any]:
    """The gates a checkpoint should pass before a closed loop, from one checkpoint's
    `evaluate_checkpoint` result and, where given, its `feelworld-ranking-probe` report, each with
    its baseline beside it. Each gate is True / False, or None where it was not measured (and
    why); the verdict is "pass" when all hold, "fail" when one fails, "incomplete" otherwise."""
    horizons = result.get("horizons", {})
    rows, missing = {}, []
    if gate_horizon < 1:
        raise ValueError(f"gate_horizon must be >= 1, got {gate_horizon}")
    for h in range(1, gate_horizon + 1):
        r = horizons.get(str(h), {})
        model, copy = r.get("latent_l1"), r.get("copy_latent_l1")
        if model is None or copy is None:
            missing.append(h)
            continue
        rows[str(h)] = {"model": model, "copy_last": copy, "pass": bool(model < copy)}
    failed = [int(h) for h, r in rows.items() if not r["pass"]]
    latent = {
        "pass": False if failed else (None if missing else True),
        "gate_horizon": gate_horizon,
        "horizons": rows,
        "failed_at": failed,
        "not_measured_at": missing,
    }
    contact = contact_gate(result)
    rank = ranking_gate(ranking)
    gates = {
        "latent_vs_copy_last": latent,
        "contact_change_f1": contact,
        "ranking_spearman": rank,
        "action_sensitivity": sensitivity_gate(result, ranking),
    }
    passes = [g["pass"] for g in gates.values()]
    verdict = "fail" if False in passes else ("pass" if all(passes) else "incomplete")
    return {"verdict": verdict, **gates}


def _rollout_metrics(
    col, pred, frames, ep, st, hs, c, n_views, data_range, policy, vdec, tdec, backbones, dec_hw, h_tab
) -> None:
    for h in hs:
        tgt = [s + c + h - 1 for s in st]
        true_v = frames.visual[0, tgt]
        lat = M.latent_image_metrics(pred.visual[:, h - 1], true_v, n_views, data_range)
        for n, v in lat.items():
            col.add(h, f"latent_{n}", v, ep.index, tgt)
        # The baseline a model must beat: the last context frame copied h steps ahead.
        last = frames.visual[0, [s + c - 1 for s in st]]
        col.add(h, "copy_latent_l1", M.mae(last, true_v), ep.index, tgt)
        if pred.tactile is not None and frames.tactile is not None:
            col.add(
                h, "tactile_latent_l1", M.mae(pred.tactile[:, h - 1], frames.tactile[0, tgt]), ep.index, tgt
            )
        if tdec is not None:
            for m, sensor in enumerate(policy.sensors):
                key = F.tactile_key(sensor)
                if key not in ep.raw:
                    continue
                dev = next(tdec.parameters()).device
                cloud = tdec(pred.tactile[:, h - 1, m].to(dev)).cpu()
                col.add(h, "chamfer_mm", M.chamfer(cloud, ep.raw[key][tgt].float()), ep.index, tgt)
        if vdec is not None:
            imgs = _decode(vdec, pred.visual[:, h - 1], n_views)  # (V*B, 3, H, W)
            real = torch.cat([_images(ep, k, tgt, dec_hw) for k in policy.camera_keys])
            b = len(st)

            def per_frame(x: Tensor, b: int = b) -> Tensor:  # mean over views -> (B,)
                return x.view(n_views, b).mean(0)

            col.add(h, "pixel_psnr", per_frame(M.psnr(imgs, real)), ep.index, tgt)
            col.add(h, "pixel_ssim", per_frame(M.ssim(imgs, real)), ep.index, tgt)
            col.add(h, "pixel_mae", per_frame(M.mae(imgs, real)), ep.index, tgt)
            if backbones.lpips is not None:
                col.add(h, "lpips", per_frame(backbones.lpips(imgs, real)), ep.index, tgt)


def _strip(pred, ep, s, hs, c, policy, vdec, dec_hw, n_views) -> dict[str, Any]:
    """Decoded predicted frames against the real ones for the first full window, view 0."""
    out: dict[str, Any] = {
        "episode": ep.index,
        "start": s,
        "horizons": hs,
        "camera": F.camera_of(policy.camera_keys[0]),
    }
    if vdec is None:
        return out
    out["pred"] = torch.stack([_decode_view(vdec, pred.visual[:1, h - 1], 0, n_views)[0] for h in hs]).numpy()
    out["real"] = torch.stack(
        [_images(ep, policy.camera_keys[0], [s + c + h - 1], dec_hw)[0] for h in hs]
    ).numpy()
    return out


def _clouds(pred, ep, s, hs, c, policy, tdec) -> dict[str, Any]:
    sensor = policy.sensors[0]
    key = F.tactile_key(sensor)
    if key not in ep.raw:
        return {}
    dev = next(tdec.parameters()).device
    sel = hs[: min(4, len(hs))]
    return {
        "episode": ep.index,
        "start": s,
        "sensor": sensor,
        "horizons": sel,
        "pred": np.stack([tdec(pred.tactile[:1, h - 1, 0].to(dev)).cpu()[0].numpy() for h in sel]),
        "real": np.stack([ep.raw[key][s + c + h - 1].float().numpy() for h in sel]),
    }


def checkpoint_name(path: str | Path) -> str:
    p = Path(path)
    parts = p.parts
    if p.name == "pretrained_model" and len(parts) >= 4 and parts[-3] == "checkpoints":
        return f"{parts[-4]}@{parts[-2]}"
    return p.name
