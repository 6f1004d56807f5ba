"""`feelworld-eval`: the paper's Tables I, II, IV and Figures 4, 5 for one or more checkpoints.

Loads each checkpoint with its pre-processor, reads the chosen episodes of a FeelWorld LeRobot
dataset once, and writes `report.json` (every number), `report.md` (the tables, side by side)
and PNG figures into `--out`. Latent-space, contact and slip metrics need no decoder; pixel
metrics need `--decoder` (from `feelworld-train-decoder`), Chamfer needs `--tactile-decoder`
(from `feelworld-pretrain-tactile`), LPIPS / FID / FVD need their backbone weights on disk.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.cli_common import add_dataset_args, check_dataset_args, log_to_console, one_line_errors
from lerobot_feelworld.eval import data as D
from lerobot_feelworld.eval import evaluate as E
from lerobot_feelworld.eval import metrics as M
from lerobot_feelworld.latent_cache import same_encoder

logger = logging.getLogger(__name__)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="feelworld-eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy-path", nargs="+", required=True, help="checkpoint folders (…/pretrained_model)")
    p.add_argument("--names", nargs="+", help="display names of the checkpoints (default: from the paths)")
    add_dataset_args(p)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--episodes", type=int, nargs="+", help="episodes to evaluate (default: all)")
    p.add_argument("--horizons", type=int, nargs="+", default=list(E.DEFAULT_HORIZONS))
    p.add_argument("--table-horizon", type=int, default=10, help="horizon of Tables I and II (paper: 10)")
    p.add_argument("--transition-window", type=int, default=E.TRANSITION_WINDOW)
    p.add_argument("--stride", type=int, default=1, help="frames between rollout start points")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--decoder", type=Path, help="visual decoder from feelworld-train-decoder")
    p.add_argument("--tactile-decoder", type=Path, help="tactile decoder from feelworld-pretrain-tactile")
    p.add_argument(
        "--lpips-weights", type=Path, help=f"torchvision AlexNet weights ({M.LPIPS_ALEX.filename})"
    )
    p.add_argument(
        "--fid-weights", type=Path, help=f"torchvision Inception-v3 weights ({M.FID_INCEPTION.filename})"
    )
    p.add_argument("--fvd-weights", type=Path, help=f"TorchScript I3D ({M.FVD_I3D.filename})")
    p.add_argument("--figure-episodes", type=int, default=2, help="episodes with a timeline figure")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--gates",
        action="store_true",
        help="report the quality gates before a closed loop: latent L1 below copying the last frame at "
        "every horizon 1..--gate-horizon (added to --horizons), contact change F1 above copying the last "
        "contact's, "
        f"ranking Spearman >= {E.GATE_SPEARMAN} (from --ranking-report)",
    )
    p.add_argument(
        "--gate-horizon",
        type=int,
        default=E.GATE_HORIZON,
        help="the latent gate holds at every horizon 1..this (default: the paper's planning horizon H)",
    )
    p.add_argument(
        "--sensitivity-horizon",
        type=int,
        default=E.SENSITIVITY_HORIZON,
        help="open-loop steps of the action-sensitivity rollouts (cut to what the episodes hold)",
    )
    p.add_argument(
        "--ranking-report",
        type=Path,
        nargs="+",
        help="feelworld-ranking-probe reports for --gates: NAME=PATH (a checkpoint's name, see --names), or one "
        "path per checkpoint in --policy-path order",
    )
    args = p.parse_args(argv)
    check_dataset_args(p, args)
    if args.names and len(args.names) != len(args.policy_path):
        p.error(f"--names has {len(args.names)} entries for {len(args.policy_path)} checkpoints")
    if min(args.stride, args.batch_size, args.gate_horizon, args.sensitivity_horizon) < 1:
        p.error("--stride, --batch-size, --gate-horizon and --sensitivity-horizon must be >= 1")
    return args


def load_backbones(args: argparse.Namespace, want_pixels: bool) -> E.Backbones:
    b = E.Backbones()
    specs = (
        ("lpips", M.LPIPS_ALEX, args.lpips_weights, M.LPIPSMetric),
        ("fid", M.FID_INCEPTION, args.fid_weights, M.InceptionFeatures),
        ("fvd", M.FVD_I3D, args.fvd_weights, M.I3DFeatures),
    )
    for attr, spec, path, cls in specs:
        found = M.resolve_weights(spec, path)  # raises WeightsMissing for a wrong explicit path
        if not want_pixels:
            b.skipped[attr] = f"{spec.metric} skipped: needs decoded frames, and no --decoder was given"
        elif found is None:
            b.skipped[attr] = M.missing_reason(spec)
        else:
            logger.info("%s backbone from %s", spec.metric, found)
            setattr(b, attr, cls(found, device=args.device))
    return b


def load_policies(args: argparse.Namespace) -> list[tuple[str, Any, Any, str]]:
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    names = args.names or [E.checkpoint_name(p) for p in args.policy_path]
    seen: dict[str, int] = {}
    out = []
    for name, path in zip(names, args.policy_path, strict=True):
        if name in seen:
            seen[name] += 1
            name = f"{name}#{seen[name]}"
        seen.setdefault(name, 1)
        if not (Path(path) / "config.json").is_file():
            raise E.EvalInputError(
                f"{path} is not a checkpoint folder (no config.json); pass …/pretrained_model"
            )
        policy = FeelWorldPolicy.from_pretrained(path).to(args.device).eval()
        pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(path))
        out.append((name, policy, pre, str(path)))
    return out


def check_decoders(policies, args) -> tuple[Any, dict[str, tuple]]:
    """The visual decoder must match every checkpoint's visual encoder and cameras (one decoder
    serves all, so the pixel metrics compare like with like); the tactile decoder applies to
    the checkpoints whose tactile encoder it was trained with, the others skip Chamfer."""
    from lerobot_feelworld.eval.decoders import load_tactile_decoder, load_visual_decoder

    vdec = None
    if args.decoder is not None:
        vdec, vcfg, venc = load_visual_decoder(args.decoder)
        vdec.to(args.device)
        for name, policy, _, path in policies:
            ours = policy.world.vision_encoder.fingerprint()
            cams = [F.camera_of(k) for k in policy.camera_keys]
            if not same_encoder(venc, ours) or vcfg["cameras"] != cams:
                raise E.EvalInputError(
                    f"decoder {args.decoder} decodes latents of visual encoder {venc} for cameras {vcfg['cameras']}, "
                    f"but checkpoint {name} ({path}) uses {ours} for cameras {cams}: checkpoints with different "
                    "encoders cannot share one decoder; train one per encoder with feelworld-train-decoder"
                )
    tdecs: dict[str, tuple] = {}
    if args.tactile_decoder is not None:
        tdec, tenc = load_tactile_decoder(args.tactile_decoder)
        tdec.to(args.device)
        for name, policy, _, _ in policies:
            if policy.world.tactile_encoder is None:
                continue
            ours = policy.world.tactile_encoder.fingerprint()
            if not same_encoder(tenc, ours):
                tdecs[name] = (
                    None,
                    f"tactile decoder {args.tactile_decoder} belongs to tactile encoder "
                    f"{tenc.get('weights_sha256_16') if tenc else None}, this checkpoint uses "
                    f"{ours['weights_sha256_16']} (source {ours['source']})",
                )
            else:
                tdecs[name] = (tdec, None)
    return vdec, tdecs


def ranking_reports(args: argparse.Namespace, names: list[str]) -> dict[str, dict]:
    """The ranking probe's reports by checkpoint name: `NAME=PATH` items, or bare paths one per
    checkpoint in --policy-path order. A report made for another checkpoint is refused."""
    items = args.ranking_report or []
    if items and not args.gates:
        raise E.EvalInputError("--ranking-report is read for the quality gates: add --gates")
    named = [str(x).partition("=") for x in items]
    if all(sep for _, sep, _ in named):
        pairs = [(n, Path(path)) for n, _, path in named]
    elif len(items) == len(names) and not any(sep for _, sep, _ in named):
        pairs = list(zip(names, map(Path, items), strict=True))
    else:
        raise E.EvalInputError(
            f"--ranking-report: NAME=PATH items, or one report per --policy-path ({len(names)}), got {items}"
        )
    policy_of = dict(zip(names, args.policy_path, strict=True))
    out: dict[str, dict] = {}
    for name, path in pairs:
        if name not in policy_of:
            raise E.EvalInputError(
                f"--ranking-report {name}=...: no checkpoint named {name!r} (names: {names})"
            )
        try:
            rep = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise E.EvalInputError(f"--ranking-report {path}: not a readable JSON report ({e})") from None
        made_for, policy = rep.get("policy_path"), policy_of[name]
        if made_for is not None and Path(made_for).resolve() != Path(policy).resolve():
            raise E.EvalInputError(
                f"--ranking-report {path}: made for checkpoint {made_for}, not for {policy}"
            )
        out[name] = rep
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    ds_all = D.open_dataset(args.repo_id, args.dataset_root)
    dataset = str(args.dataset_root or args.repo_id)
    lengths = D.episode_lengths(ds_all)
    episodes = args.episodes if args.episodes is not None else sorted(lengths)
    bad = [e for e in episodes if e not in lengths]
    if bad:
        raise E.EvalInputError(f"episodes {bad} are not in dataset {dataset} (it has {sorted(lengths)})")
    lengths = {e: lengths[e] for e in episodes}
    feats = ds_all.meta.features
    has_labels = F.CONTACT_KEY in feats

    policies = load_policies(args)
    rankings = ranking_reports(args, [name for name, *_ in policies])
    horizons = set(args.horizons)
    if args.gates:  # the gate's horizons that the episodes hold (the rest are reported as not measured)
        fits = max(lengths.values()) - max(p.config.n_context for _, p, _, _ in policies)
        horizons |= {h for h in range(1, args.gate_horizon + 1) if h <= fits}
    settings = E.Settings(
        horizons=tuple(sorted(horizons)),
        table_horizon=args.table_horizon,
        transition_window=args.transition_window,
        stride=args.stride,
        batch_size=args.batch_size,
        device=args.device,
        sensitivity_horizon=args.sensitivity_horizon,
    )
    report: dict[str, Any] = {
        "dataset": dataset,
        "episodes": episodes,
        "frames": int(sum(lengths.values())),
        "fps": ds_all.fps,
        "settings": {
            "horizons": list(settings.horizons),
            "table_horizon": settings.table_horizon,
            "table_horizon_used": E.table_horizon(settings),
            "transition_window": settings.transition_window,
            "stride": settings.stride,
            "sensitivity_horizon": settings.sensitivity_horizon,
            "gate_horizon": args.gate_horizon,
        },
        "definitions": {
            "latent_l1": "mean absolute error of the visual latents (= latent MAE, the training loss L_vis)",
            "latent_psnr": "10 log10(R^2 / MSE), R = max - min of the true visual latents of the evaluated frames",
            "latent_ssim": "SSIM with one window over each view's token grid, per channel, averaged",
            "pixel_*": "decoded predicted frames against the real frames resized to the decoder's size, in [0, 1]",
            "chamfer_mm": "decoded predicted cloud against the measured one: mean nearest-neighbour distance, "
            "both directions summed (mm)",
            "transition": f"frames with |t - onset or offset| <= {settings.transition_window}",
            "contact / slip": "one-step-ahead predictions thresholded at each checkpoint's gate_threshold",
            "contact copy_last": "copy-last-contact: c_t predicted as c_t-1, the last context frame's contact",
            "contact change_f1": "F1 of predicted contact changes (c_hat_t != c_t-1) against true ones (c_t != c_t-1) "
            "at the exact frame; onset_f1: 0 -> 1 only, release_f1: 1 -> 0 only; copy-last scores 0 where changes happen",
            "action_sensitivity": "visual latent L1 over sensitivity_horizon open-loop steps fed the true actions, the "
            "last executed command held, another window's actions (half the windows away) and the mean action "
            "(normalised 0); ratio = min(hold, shuffled) / true",
        },
        "skipped": [],
        "checkpoints": {},
    }
    if not has_labels:
        report["skipped"].append(
            f"contact / slip metrics and the Table II phases: dataset {dataset} has no '{F.CONTACT_KEY}' labels"
        )
    elif F.SLIP_KEY not in feats:
        report["skipped"].append(f"slip metrics: dataset {dataset} has no '{F.SLIP_KEY}' labels")

    # Every check before the long run.
    runnable = []
    for name, policy, pre, path in policies:
        entry: dict[str, Any] = {
            "path": path,
            "ablation": policy.config.ablation,
            "n_context": policy.config.n_context,
            "tactile_encoder": policy.config.tactile_encoder,
            "encoders": policy.world.fingerprint(),
        }
        report["checkpoints"][name] = entry
        E.check_compatible(policy, feats, name, dataset)
        E.check_horizons(settings, policy.config.n_context, lengths, name)
        if (
            policy.world.model.dynamics.mode == "gated"
            and policy.config.ablation != "no_gate"
            and not has_labels
        ):
            entry["error"] = (
                "this contact-gated model gates its observed frames with contact labels, which the dataset lacks"
            )
            logger.warning("%s: %s", name, entry["error"])
            continue
        E.probe_rollout(policy, max(settings.horizons))
        runnable.append((name, policy, pre, path))
    vdec, tdecs = check_decoders(policies, args)
    backbones = load_backbones(args, want_pixels=vdec is not None)
    report["skipped"] += list(backbones.skipped.values())
    if vdec is None:
        report["skipped"].append(
            "pixel PSNR / SSIM / MAE: no --decoder given (latent-space metrics are reported)"
        )
    if args.tactile_decoder is None:
        report["skipped"].append("Chamfer: no --tactile-decoder given (tactile latent L1 is reported)")

    keys = sorted({*feats} - {"timestamp", "frame_index", "episode_index", "index", "task_index"})
    eps: list[E.Episode] = []
    from tqdm import tqdm

    for e in tqdm(episodes, desc="read episodes"):
        ds = D.open_dataset(args.repo_id, args.dataset_root, episodes=[e])
        raw = D.episode_tensors(ds, [k for k in keys if feats[k]["dtype"] not in ("string",)])
        for k in (F.STATE_KEY, F.ACTION_KEY, *(k for k in raw if F.is_tactile_key(k))):
            D.check_finite(k, raw[k], f"dataset {dataset}, episode {e}")
        contact = raw[F.CONTACT_KEY].numpy().round().astype(int) if F.CONTACT_KEY in raw else None
        slip = raw[F.SLIP_KEY].numpy().round().astype(int) if F.SLIP_KEY in raw else None
        eps.append(E.Episode(index=e, raw=raw, contact=contact, slip=slip))

    results = {}
    for name, policy, pre, _ in runnable:
        vd = (vdec, None) if vdec is not None else None
        td = tdecs.get(name)
        res = E.evaluate_checkpoint(policy, pre, name, eps, settings, backbones, vd, td)
        results[name] = res
        report["checkpoints"][name]["result"] = res
        if args.gates:
            gates = E.quality_gates(res, rankings.get(name), args.gate_horizon)
            report["checkpoints"][name]["gates"] = gates
            logger.info("%s: quality gates %s", name, gates["verdict"])
    report["figures"] = figures(results, runnable, args)
    return report


def figures(results, runnable, args) -> list[str]:
    from lerobot_feelworld.eval import figures as FIG

    out = []
    if (p := FIG.horizon_figure(results, args.out / "horizons.png")) is not None:
        out.append(p.name)
    for name, policy, _, _ in runnable:
        cams = [F.camera_of(k) for k in policy.camera_keys]
        for ep in list(results[name]["timelines"])[: args.figure_episodes]:
            safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
            p = FIG.timeline_figure(name, results[name], ep, cams, args.out / f"timeline_{safe}_ep{ep}.png")
            out.append(p.name)
    for fn, file in ((FIG.strip_figure, "frames.png"), (FIG.clouds_figure, "tactile_clouds.png")):
        if (p := fn(results, args.out / file)) is not None:
            out.append(p.name)
    return out


def _json_ready(x):
    if isinstance(x, dict):
        return {k: _json_ready(v) for k, v in x.items() if k not in ("strip", "clouds")}
    if isinstance(x, list | tuple):
        return [_json_ready(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def main(argv: list[str] | None = None) -> None:
    from lerobot_feelworld.eval.report import markdown

    log_to_console()
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    errors = (E.EvalInputError, M.WeightsMissing, FileNotFoundError, ValueError, KeyError, IndexError)
    with one_line_errors("feelworld-eval", *errors):
        report = run(args)
    report = _json_ready(report)
    (args.out / "report.json").write_text(json.dumps(report, indent=2))
    (args.out / "report.md").write_text(markdown(report))
    logger.info(
        "Wrote %s, %s and %d figures",
        args.out / "report.json",
        args.out / "report.md",
        len(report["figures"]),
    )


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    main()
