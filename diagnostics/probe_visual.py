"""Linear probes of privileged twin state from frozen visual latents (issue 22, item 2).

On a twin dataset (`feelworld-sim-demos` -> `feelworld-convert`), every frame's privileged state
is regenerated from the twin: each raw episode (`--raw-dir`, its `sim_seed` and `perturbation`)
is replayed with the same expert, and at the converted frames (raw ticks 0, 5, 10, ...: 30 Hz ->
6 fps) the tool point (m), the gripper opening (mm, from the finger joints) and the object
position (m) are read. The replay is checked against the recording: the replayed joint state
must equal the dataset's `observation.state` at every frame.

Features: the frozen `VisionEncoder` latents of every camera (pooled tokens, flattened,
concatenated), for each `--encoder NAME=PATH` and for the preset's random initialisation; and raw
pixels (each camera at `--pixel-size`, flattened). A ridge regression (standardised features,
ridge chosen on the last quarter of the training episodes) is fitted on `--train-episodes` and
scored on `--heldout-episodes`: R^2 per target group (mean over its coordinates).

    python diagnostics/probe_visual.py --raw-dir RAW --dataset-root DATASET --repo-id ID \\
        --train-episodes 0:36 --heldout-episodes 36:48 --encoder sigreg=ENC_DIR [--json out.json]

Measured (2-core CPU, one thread; chip, 48 episodes x 48 frames at 96 px, failure share 0.3,
seed 0; cameras cam_high + cam_right_wrist; realtime_cpu encoder at 64 px, 2x2 pool; encoders
pretrained on episodes 0-35 for 1000 steps, batch 64: sigreg lr 1e-3 in 138 s, vjepa lr 5e-4 in
93 s; probes fitted on episodes 0-35, held-out R^2 on 36-47):

| features | tool point | gripper opening | object position |
| --- | --- | --- | --- |
| random init (768) | 0.977 | 0.958 | 0.953 |
| vjepa (768) | 0.976 | 0.990 | 0.951 |
| sigreg (768) | 0.944 | 0.932 | 0.923 |
| raw pixels 32 px (6144) | 0.981 | 0.996 | 0.950 |
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import h5py
import numpy as np
import torch

from lerobot_feelworld.cli_common import add_dataset_args, log_to_console
from lerobot_feelworld.eval import data as D
from lerobot_feelworld.eval.pretrain_visual import camera_keys, load_frames, parse_episodes

logger = logging.getLogger("probe_visual")

TICKS_PER_FRAME = 5  # 30 Hz raw -> 6 fps
GROUPS = {"tool_point_m": slice(0, 3), "gripper_opening_mm": slice(3, 4), "object_position_m": slice(4, 7)}


def replay(path: Path, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """-> privileged (frames, 7): tool point xyz, opening, object xyz; and the joint state (frames, 7)."""
    from lerobot_feelworld.sim.core import TwinSim
    from lerobot_feelworld.sim.expert import Expert

    with h5py.File(path) as f:
        seed, perturbation = int(f.attrs["sim_seed"]), str(f.attrs["perturbation"])
        task = "chip" if "chip" in str(f.attrs["task"]).lower() else None
    if perturbation == "play" or task is None:
        raise ValueError(
            f"{path}: only the scripted chip expert is replayed here (got {perturbation}, {task})"
        )
    sim = TwinSim("chip")
    sim.reset(seed)
    expert = Expert(sim, None if perturbation == "none" else perturbation, np.random.default_rng(seed))
    priv, state, t = [], [], 0
    while len(priv) < frames:
        for cmd in sim.control_ticks(expert.act()):
            if t % TICKS_PER_FRAME == 0 and len(priv) < frames:
                tcp = sim.tcp()[0]
                opening = 2000.0 * sim.data.qpos[sim.finger_qadr].mean()
                priv.append(np.concatenate([tcp, [opening], sim.task.object_pos(sim.data)]))
                state.append(sim.state())
            sim.tick(cmd)
            t += 1
    sim.close()
    return np.asarray(priv, np.float64), np.asarray(state, np.float64)


def ridge_r2(x_tr, y_tr, x_te, y_te, inner: int) -> tuple[dict[str, float], float]:
    """Ridge (dual form: features may outnumber frames), lambda chosen on the last `inner` rows
    of the training set; -> R^2 per group on the held-out set, and the lambda."""
    mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-6
    ymu = y_tr.mean(0)

    def fit(a, b, lam):
        a = (a - mu) / sd
        k = a @ a.T
        alpha = torch.linalg.solve(k + lam * torch.eye(len(a), dtype=a.dtype), b - ymu)
        return lambda x: ((x - mu) / sd) @ (a.T @ alpha) + ymu

    def r2(pred, y):
        res, tot = ((pred - y) ** 2).sum(0), ((y - y.mean(0)) ** 2).sum(0)
        return 1 - res / tot

    best = None
    for lam in (1e-1, 1e0, 1e1, 1e2, 1e3, 1e4):
        score = r2(fit(x_tr[:-inner], y_tr[:-inner], lam)(x_tr[-inner:]), y_tr[-inner:]).mean().item()
        if best is None or score > best[0]:
            best = (score, lam)
    per = r2(fit(x_tr, y_tr, best[1])(x_te), y_te)
    return {g: float(per[s].mean()) for g, s in GROUPS.items()}, best[1]


def main() -> None:
    log_to_console()
    torch.set_num_threads(1)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_dataset_args(p)
    p.add_argument("--raw-dir", type=Path, required=True)
    p.add_argument("--train-episodes", required=True)
    p.add_argument("--heldout-episodes", required=True)
    p.add_argument("--encoder", action="append", default=[], help="NAME=PATH of a pretrained encoder")
    p.add_argument("--preset", default="realtime_cpu")
    p.add_argument("--pixel-size", type=int, default=32)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    from lerobot_feelworld.presets import PRESETS
    from lerobot_feelworld.world_model.encoders import VisionEncoder

    preset = PRESETS[args.preset]
    size, pool = preset["image_size"], preset["visual_pool_grid"]
    ds = D.open_dataset(args.repo_id, args.dataset_root)
    lengths = D.episode_lengths(ds)
    train_eps = parse_episodes(args.train_episodes, list(lengths))
    held_eps = parse_episodes(args.heldout_episodes, list(lengths))
    keys = camera_keys(ds, None)
    raw = sorted(args.raw_dir.glob("episode_*.hdf5"), key=lambda q: int(q.stem.split("_")[1]))
    states = D.columns(ds, ["observation.state"])["observation.state"]

    def targets(eps):
        out = []
        for e in eps:
            priv, st = replay(raw[e], lengths[e])
            err = np.abs(st - states[e].numpy()).max()
            if err > 1e-4:
                raise ValueError(f"episode {e}: the replay's state differs from the dataset's by {err}")
            out.append(priv)
        return torch.tensor(np.concatenate(out))

    y_tr, y_te = targets(train_eps), targets(held_eps)
    logger.info("Replayed %d + %d frames; the replayed states match the dataset's", len(y_tr), len(y_te))
    frames = {}
    for name, eps in (("train", train_eps), ("heldout", held_eps)):
        f, _ = load_frames(ds, eps, keys, size)
        frames[name] = f.view(-1, len(keys), *f.shape[1:])  # (N, V, 3, S, S)

    def latents(enc, f):
        with torch.no_grad():
            return torch.cat(
                [
                    enc(f[i : i + 64].flatten(0, 1).float() / 255).view(len(f[i : i + 64]), -1)
                    for i in range(0, len(f), 64)
                ]
            ).double()

    feats = {}
    encoders = {"random": VisionEncoder(None, size, pool, arch=preset["vision_encoder_arch"], seed=0)}
    encoders.update({n: VisionEncoder(pth, size, pool) for n, pth in (e.split("=", 1) for e in args.encoder)})
    for name, enc in encoders.items():
        feats[name] = (latents(enc, frames["train"]), latents(enc, frames["heldout"]))

    def pixels(f):
        x = torch.nn.functional.interpolate(
            f.flatten(0, 1).float() / 255, size=args.pixel_size, antialias=True, mode="bilinear"
        )
        return x.reshape(len(f), -1).double()

    feats["pixels"] = (pixels(frames["train"]), pixels(frames["heldout"]))
    inner = sum(lengths[e] for e in train_eps[-max(1, len(train_eps) // 4) :])
    rows = {}
    for name, (a, b) in feats.items():
        r2, lam = ridge_r2(a, y_tr, b, y_te, inner)
        rows[name] = {**r2, "features": a.shape[1], "ridge": lam}
        logger.info("%-10s %s", name, "  ".join(f"{k} {v:.3f}" for k, v in r2.items()))
    report = {
        "dataset": str(args.dataset_root),
        "train_episodes": train_eps,
        "heldout_episodes": held_eps,
        "frames": [len(y_tr), len(y_te)],
        "cameras": keys,
        "preset": args.preset,
        "encoders": {n: getattr(e, "source", None) for n, e in encoders.items()},
        "r2": rows,
    }
    print("| features | " + " | ".join(GROUPS) + " |\n| --- |" + " --- |" * len(GROUPS))
    for name, r in rows.items():
        print(f"| {name} ({r['features']}) | " + " | ".join(f"{r[g]:.3f}" for g in GROUPS) + " |")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
