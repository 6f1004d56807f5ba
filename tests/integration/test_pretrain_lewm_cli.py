"""`feelworld-pretrain-visual --objective lewm` on a LeRobot dataset: windows of 4 frames inside
one episode with the dataset's normalised actions, the record, and an encoder that loads with
`--policy.vision_encoder=OUT`."""

from __future__ import annotations

import json

import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.eval import data as D
from lerobot_feelworld.eval import pretrain_visual as pv
from lerobot_feelworld.world_model.encoders import PRETRAINING_RECORD

from helpers import CAMERAS, tiny_policy
from tiny_dataset import write_tiny_dataset


@pytest.mark.e2e
def test_lewm_cli_trains_on_windows_inside_episodes_and_writes_a_loadable_encoder(tmp_path, monkeypatch):
    from transformers import VJEPA2Model

    # Episodes of 5 frames: a window of 4 fits twice in each, and 3 more per boundary would cross.
    root = write_tiny_dataset(tmp_path / "ds", episodes=3, frames=5)
    seen = {}
    train = pv.train_objective

    def spy(frames, pairs, arch, image_size, settings, windows=None, window_actions=None):
        seen.update(frames=frames, settings=settings, windows=windows, actions=window_actions)
        return train(frames, pairs, arch, image_size, settings, windows, window_actions)

    monkeypatch.setattr(pv, "train_objective", spy)
    out = tmp_path / "encoder"
    pv.main(
        ["--dataset-root", str(root), "--repo-id", "local/tiny_feelworld", "--out", str(out)]
        + ["--preset", "tiny", "--objective", "lewm", "--episodes", "0,2", "--predictor-depth", "1"]
        + ["--steps", "4", "--batch-size", "4", "--seed", "0", "--threads", "1"]
    )

    # The windows: 2 per camera and episode, each 4 consecutive steps of one camera in one episode.
    views, windows = len(CAMERAS), seen["windows"]
    assert windows.shape == (2 * 2 * views, 4) and seen["frames"].shape[0] == 2 * 5 * views
    ds = D.open_dataset("local/tiny_feelworld", root)
    hf = ds.hf_dataset.with_format("torch")
    ep = torch.as_tensor(hf["episode_index"][:])
    rows = torch.cat([torch.nonzero(ep == e).flatten() for e in (0, 2)])  # the loaded steps' rows
    raw = torch.stack(list(hf[F.ACTION_KEY][:]))
    stats = ds.meta.stats[F.ACTION_KEY]
    mean, std = torch.as_tensor(stats["mean"]).float(), torch.as_tensor(stats["std"]).float()
    for w, acts in zip(windows.tolist(), seen["actions"], strict=True):
        steps = torch.tensor([i // views for i in w])
        assert len({i % views for i in w}) == 1 and (steps.diff() == 1).all(), w
        assert len(set(ep[rows[steps]].tolist())) == 1, w  # never across an episode
        # a_t of the first 3 frames, normalised as the policy's MEAN_STD normaliser.
        assert torch.allclose(acts, (raw[rows[steps[:3]]] - mean) / (std + 1e-8), atol=1e-6)
    assert seen["settings"].sigreg_weight == 0.09 and seen["settings"].history == 3

    record = json.loads((out / PRETRAINING_RECORD).read_text())
    assert record["objective"] == "lewm" and record["steps"] == 4 and record["dataset"]["episodes"] == [0, 2]
    assert record["dataset"]["windows"] == len(windows)
    s = record["settings"]
    assert (s["sigreg_weight"], s["history"], s["predictor_depth"], s["pool_grid"]) == (0.09, 3, 1, 2)
    assert (
        record["prediction_last_50"] > 0 and record["sigreg_last_50"] > 0 and record["seconds_per_step"] > 0
    )

    pol = tiny_policy(vision_encoder=str(out))  # the config value --policy.vision_encoder=OUT sets
    saved = VJEPA2Model.from_pretrained(out).encoder.state_dict()
    loaded = pol.vision_encoder.backbone.state_dict()
    assert saved.keys() == loaded.keys() and all(torch.equal(saved[k], loaded[k]) for k in saved)
    random_weights = tiny_policy().vision_encoder.backbone.state_dict()
    assert any(not torch.equal(saved[k], random_weights[k]) for k in saved)  # trained, not the init
    assert pol.world.fingerprint()["visual"]["pretraining"]["objective"] == "lewm"


def test_lewm_on_episodes_too_short_for_a_window_is_refused(tmp_path):
    root = write_tiny_dataset(tmp_path / "ds", episodes=2, frames=3)
    with pytest.raises(
        SystemExit, match=r"^feelworld-pretrain-visual: the lewm objective needs windows of 4"
    ):
        pv.main(
            ["--dataset-root", str(root), "--out", str(tmp_path / "enc"), "--preset", "tiny"]
            + ["--objective", "lewm", "--steps", "1", "--threads", "1"]
        )
