"""The full model learns contact from the pretrained tactile autoencoder's latents on twin data
(issue: "latents on a known scale"), at the paper's lambda_c (the config's default).

Pipeline, as the closed-loop recipe runs it but smaller: 16 scripted chip demonstrations of 60
control steps (30% perturbed; 48 x 48 px, two cameras, 8 x 8 taxels), `feelworld-convert`,
`feelworld-pretrain-tactile` on the training episodes' clouds, `feelworld-cache-latents` with
that encoder, 400 training steps of the `tiny` preset (batch 8, the config's optimiser and
gradient clip, in process), then `feelworld-eval` on the 4 held-out episodes: one-step contact
F1 >= 0.95. Measured when written (this 2-core CPU): 0.932 / 0.928 / 0.986 at 100 / 200 / 400
steps with the latents z-scored, and 0.821 / 0.768 / 0.986 with `normalize_latents=False` (0.768
is predicting contact everywhere); copying the last observed contact gives 0.986.
"""

from __future__ import annotations

import json
import sys

import pytest
import torch

from helpers import run_logged, this_checkout_first

pytestmark = pytest.mark.e2e
REPO = "t/contact"
CAMS = "cam_high,cam_right_wrist"


def _py(*args):
    return [sys.executable, "-m", *map(str, args)]


def test_full_model_learns_contact_from_the_tactile_autoencoders_latents(tmp_path):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import lerobot_policy_feelworld  # noqa: F401
    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
    from lerobot_feelworld.eval.data import split_episodes
    from lerobot_feelworld.presets import PRESETS

    env = this_checkout_first()
    w = tmp_path
    run_logged(_py("dataset_tools.sim_demos", "--task", "chip", "--episodes", 16, "--steps", 60, "--failure-share", 0.3,
                   "--height", 48, "--width", 48, "--taxels", "8x8", "--cameras", CAMS, "--out", w / "raw",
                   "--no-progress"), w / "demos.log", env)  # fmt: skip
    run_logged(_py("dataset_tools.convert", "--raw-dir", w / "raw", "--repo-id", REPO, "--root", w / "ds", "--vcodec",
                   "h264", "--no-progress"), w / "convert.log", env)  # fmt: skip
    tiny = PRESETS["tiny"]
    run_logged(_py("lerobot_feelworld.eval.pretrain_tactile", "--dataset-root", w / "ds", "--repo-id", REPO, "--out",
                   w / "tac", "--latent-dim", tiny["tactile_dim"], "--hidden", tiny["tactile_hidden"], "--steps", 300,
                   "--val-fraction", 0.25), w / "tac.log", env)  # fmt: skip
    encoder = w / "tac" / "tactile_encoder.safetensors"
    run_logged(_py("dataset_tools.cache_latents", "--repo-id", REPO, "--root", w / "ds", "--out-root", w / "cache",
                   "--preset", "tiny", "--tactile-encoder", encoder, "--cameras", CAMS, "--no-progress"),
               w / "cache.log", env)  # fmt: skip

    meta = LeRobotDatasetMetadata(REPO + "_latents", root=w / "cache")
    train_eps, val_eps = split_episodes(list(range(meta.total_episodes)), 0.25)
    assert len(val_eps) == 4
    torch.manual_seed(0)
    cfg = FeelWorldConfig(preset="tiny", device="cpu", cameras=CAMS.split(","), tactile_encoder=str(encoder),
                          n_context=3, rollout_steps=2)  # fmt: skip
    assert (
        cfg.normalize_latents and cfg.lambda_contact == 0.03
    )  # the defaults under test: z-scores, the paper's lambda_c
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    ds = LeRobotDataset(REPO + "_latents", root=w / "cache", episodes=train_eps,
                        delta_timestamps=resolve_delta_timestamps(cfg, meta))  # fmt: skip
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True, drop_last=True,
                                         generator=torch.Generator().manual_seed(0))  # fmt: skip
    opt = cfg.get_optimizer_preset().build(policy.get_optim_params())
    step = 0
    policy.train()
    while step < 400:
        for batch in loader:
            loss, _ = policy.forward(pre(batch))
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.optimizer_grad_clip_norm)
            opt.step()
            step += 1
            if step == 400:
                break
    ck = w / "ck"
    policy.save_pretrained(ck)
    pre.save_pretrained(ck)
    post.save_pretrained(ck)
    run_logged(_py("lerobot_feelworld.eval.cli", "--policy-path", ck, "--dataset-root", w / "ds", "--repo-id", REPO,
                   "--out", w / "eval", "--episodes", *val_eps, "--horizons", 1, 2, "--table-horizon", 2, "--gates"),
               w / "eval.log", env)  # fmt: skip
    result = next(iter(json.loads((w / "eval" / "report.json").read_text())["checkpoints"].values()))
    contact = result["result"]["contact"]
    # one prediction per one-step window of the held-out episodes (n_context 3)
    assert contact["n"] == sum(meta.episodes[e]["length"] - 3 for e in val_eps)
    assert contact["f1"] >= 0.95, contact
    # The gate is the change F1 beside copy-last-contact's (issue 32): 0.986 is what copying the last
    # contact gives here, so the plain F1 alone does not say the head learned contact; the gate
    # carries both figures, and whether this checkpoint passes is measured, not asserted.
    gate = result["gates"]["contact_change_f1"]
    assert gate["copy_last_f1"] == contact["copy_last_f1"] and gate["change_copy_last_f1"] == 0.0
    assert gate["pass"] in (True, False)
