"""End to end: pretrain the tactile encoder, train two Table I ablations with the stock
`lerobot-train` (the full model on the pretrained tactile encoder, and visual_only), train one
visual decoder, and compare both checkpoints with `feelworld-eval`."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import BIN, run_logged, tiny_train_flags
from tiny_dataset import write_tiny_dataset

pytestmark = pytest.mark.e2e

REPO = "local/tiny_feelworld"
FRAMES, EPISODES, C = 16, 3, 3


def _run(args, log: Path, env_extra=None, timeout=900) -> str:
    return run_logged(args, log, env_extra, timeout)


def _train(ds: Path, out: Path, *extra):
    flags = tiny_train_flags(REPO, ds, out, steps=4, save_freq=4, n_context=C)
    _run([str(BIN / "lerobot-train"), *flags, *extra], out.parent / f"{out.name}.log")
    return out / "checkpoints" / "last" / "pretrained_model"


def test_train_two_ablations_and_compare_them(tmp_path):
    ds = write_tiny_dataset(tmp_path / "tiny", episodes=EPISODES, frames=FRAMES)
    py = [sys.executable, "-m"]
    _run(
        [*py, "lerobot_feelworld.eval.pretrain_tactile", "--dataset-root", str(ds), "--repo-id", REPO,
         "--out", str(tmp_path / "tactile"), "--steps", "100", "--latent-dim", "16", "--hidden", "32"],
        tmp_path / "pretrain.log",
    )  # fmt: skip
    enc = tmp_path / "tactile" / "tactile_encoder.safetensors"
    full = _train(ds, tmp_path / "full", "--policy.ablation=full", f"--policy.tactile_encoder={enc}")
    vis = _train(
        ds, tmp_path / "visual_only", "--policy.ablation=visual_only", "--policy.planner_cost=visual_only"
    )
    _run(
        [*py, "lerobot_feelworld.eval.train_decoder", "--policy-path", str(full), "--dataset-root", str(ds),
         "--repo-id", REPO, "--out", str(tmp_path / "decoder.safetensors"), "--steps", "20", "--dim", "32",
         "--heads", "2", "--depth", "1"],
        tmp_path / "decoder.log",
    )  # fmt: skip
    out = tmp_path / "eval"
    log = _run(
        [*py, "lerobot_feelworld.eval.cli", "--policy-path", str(full), str(vis), "--names", "full",
         "visual_only", "--dataset-root", str(ds), "--repo-id", REPO, "--out", str(out), "--horizons", "1",
         "2", "5", "10", "--decoder", str(tmp_path / "decoder.safetensors"), "--tactile-decoder",
         str(tmp_path / "tactile" / "tactile_decoder.safetensors")],
        tmp_path / "eval.log",
        env_extra={"TORCH_HOME": str(tmp_path / "no_torch_cache")},  # no LPIPS / FID / FVD weights
    )  # fmt: skip
    assert "rollouts" in log  # progress bars
    rep = json.loads((out / "report.json").read_text())
    f = rep["checkpoints"]["full"]["result"]
    v = rep["checkpoints"]["visual_only"]["result"]
    assert rep["settings"]["table_horizon_used"] == 10
    for r in (f, v):
        t1 = r["table1"]
        assert 3 < t1["pixel_psnr"] < 40 and -1 <= t1["pixel_ssim"] <= 1 and 0 < t1["pixel_mae"] < 1
        assert t1["latent_l1"] > 0 and np.isfinite(t1["latent_psnr"])
        assert r["horizons"]["1"]["windows"] == EPISODES * (FRAMES - C)
        assert r["horizons"]["10"]["windows"] == EPISODES * (FRAMES - C - 10 + 1)
        assert "lpips" not in t1 and "fid" not in t1
    # The full model reads the pretrained tactile encoder, so the tactile decoder applies.
    assert f["table1"]["chamfer_mm"] > 0 and "chamfer" not in f["skipped"]
    assert f["contact"]["n"] == EPISODES * (FRAMES - C) and f["slip"]["n"] == EPISODES * (FRAMES - C)
    assert "tactile" in v["skipped"] and "slip" in v["skipped"] and "contact" not in v["skipped"]
    assert v["contact"]["n"] == EPISODES * (FRAMES - C)  # the vision-only contact head (Table II)
    assert f["gate_contribution"]["cam_high"]["mean_free_space"] == 0.0
    assert any("alexnet-owt-7be5be79.pth" in s for s in rep["skipped"])  # LPIPS left out, and why
    md = (out / "report.md").read_text()
    for section in ("Table I", "Table II", "Table IV", "Fig. 4", "Fig. 5 d", "Skipped metrics"):
        assert section in md
    assert "| full |" in md and "| visual_only |" in md
    for name in ("horizons.png", "frames.png", "tactile_clouds.png", "timeline_full_ep0.png"):
        assert name in rep["figures"] and (out / name).stat().st_size > 5000
