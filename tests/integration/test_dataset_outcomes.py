"""Outcomes reach the dataset: what `feelworld-sim-demos` writes in each raw file (outcome,
perturbation, seed, hidden properties) is read, carried by `feelworld-convert` into
`meta/feelworld_episodes.jsonl` (one record per episode index, kept through reruns and resumes),
used by the policy's default goal picker, and shown by `feelworld-viz`.

Raw files: two tiny twin demos from `dataset_tools.sim_demos.generate` (16 x 16 images, 4 x 4
taxels, 6 control steps: too short to succeed, so both are "missed"), and recorder files
(`raw_files.write_recorder`) given outcome attributes by hand, spelled out as the demo writer
names them, where a test needs a success after a failure.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from dataset_tools import imeta_layout as L
from dataset_tools import sim_demos, viz
from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.imeta_hdf5 import ImetaHdf5Reader
from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.goals import EPISODES_FILE, choose_goal_episode, episode_records, goal_from_dataset
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

from helpers import tiny_config
from raw_files import write_recorder
from tiny_dataset import write_tiny_dataset

DEMOS = sim_demos.DemoConfig(task="chip", steps=6, height=16, width=16, taxels=(4, 4), seed=0)
# Outcomes given by hand (episode index -> attributes as feelworld-sim-demos writes them).
HAND = {
    0: {
        "outcome": "broken",
        "perturbation": "strong",
        "sim_seed": 11,
        "sim_hidden": '{"break_force_n": 4.5}',
    },
    1: {"outcome": "success", "perturbation": "none", "sim_seed": 12, "sim_hidden": '{"break_force_n": 6.0}'},
    2: {"outcome": "success", "perturbation": "slip_recover", "sim_seed": 13, "sim_hidden": "{}"},
}


def cfg(raw: Path, root: Path, **kw) -> ConvertConfig:
    return ConvertConfig(raw_dir=raw, repo_id="t/outcomes", root=root, vcodec="h264", progress=False, **kw)


def lines(root: Path) -> list[dict]:
    """meta/feelworld_episodes.jsonl read as plain JSON lines (not through the project's reader)."""
    return [json.loads(x) for x in (root / "meta" / "feelworld_episodes.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def sim_raw(tmp_path_factory) -> tuple[Path, list[dict]]:
    """Three twin demos and the demo writer's own summary of each."""
    d = tmp_path_factory.mktemp("sim_raw")
    summaries = sim_demos.generate(d, 3, DEMOS, progress=False)
    return d, summaries


@pytest.fixture(scope="module")
def hand_raw(tmp_path_factory) -> Path:
    """Recorder files with hand-written outcomes: episode 0 broken, 1 and 2 successful; a fourth,
    a real recording, says nothing."""
    d = tmp_path_factory.mktemp("hand_raw")
    for i in range(4):
        path = d / f"episode_{i}.hdf5"
        write_recorder(path, T=30)
        with h5py.File(path, "a") as f:
            # Each episode's states tell it apart: the episode number in the gripper column (mm).
            f["observation/state"][:, 6] = f["observation/state"][:, 6] + 10.0 * i
            for k, v in HAND.get(i, {}).items():
                f.attrs[k] = v
    return d


@pytest.fixture(scope="module")
def hand_converted(hand_raw, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("hand_out") / "ds"
    convert(cfg(hand_raw, root))
    return root


# ---------------------------------------------------------------- reader


@pytest.mark.e2e
def test_the_reader_reads_the_outcome_the_demo_writer_writes(sim_raw):
    raw_dir, summaries = sim_raw
    assert (sim_demos.ATTR_OUTCOME, sim_demos.ATTR_PERTURBATION) == (L.ATTR_OUTCOME, L.ATTR_PERTURBATION)
    assert (sim_demos.ATTR_SIM_SEED, sim_demos.ATTR_SIM_HIDDEN) == (L.ATTR_SIM_SEED, L.ATTR_SIM_HIDDEN)
    reader = ImetaHdf5Reader()
    for s, path in zip(summaries, reader.list_episodes(raw_dir), strict=True):
        with h5py.File(path, "r") as f:
            hidden = json.loads(f.attrs["sim_hidden"])
        got = reader.read(path).outcome
        assert got == {
            "outcome": s["outcome"],
            "perturbation": s["perturbation"],
            "seed": s["sim_seed"],
            "hidden": hidden,
        }
        assert hidden and all(isinstance(v, float) for v in hidden.values())


def test_a_real_recording_has_no_outcome_and_a_bad_one_names_the_attribute(hand_raw, tmp_path):
    reader = ImetaHdf5Reader()
    assert reader.read(hand_raw / "episode_3.hdf5").outcome is None
    bad = tmp_path / "episode_0.hdf5"
    shutil.copy(hand_raw / "episode_0.hdf5", bad)
    with h5py.File(bad, "a") as f:
        f.attrs["sim_hidden"] = "{not json"
    with pytest.raises(Exception, match=r"attrs\['sim_hidden'\].*JSON"):
        reader.read(bad)


# ---------------------------------------------------------------- converter


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_conversion_keeps_outcomes_per_episode_through_reruns(sim_raw, tmp_path):
    """Two demos converted, a rerun (nothing to do), then a third demo appended by a resumed run:
    one record per episode index, equal to what the demo writer wrote, never lost or repeated."""
    src, summaries = sim_raw
    raw = tmp_path / "raw"
    raw.mkdir()
    for i in (0, 1):
        shutil.copy(src / f"episode_{i}.hdf5", raw / f"episode_{i}.hdf5")
    root = tmp_path / "ds"

    def check(records, n):
        assert [r["episode_index"] for r in records] == list(range(n))
        for r, s in zip(records, summaries[:n], strict=True):
            assert r["name"] == f"episode_{s['episode']}.hdf5" and r["source"].endswith(r["name"])
            assert (r["outcome"], r["perturbation"], r["seed"]) == (
                s["outcome"],
                s["perturbation"],
                s["sim_seed"],
            )
            assert r["success"] == (s["outcome"] == "success") and isinstance(r["hidden"], dict)
            assert r["frames"] == s["frames_6fps"]

    convert(cfg(raw, root))
    first = (root / EPISODES_FILE).read_bytes()
    check(lines(root), 2)
    report = convert(cfg(raw, root))  # rerun: every episode done, the journal resumes
    assert (len(report.converted), report.already_done) == (0, 2)
    assert (root / EPISODES_FILE).read_bytes() == first
    shutil.copy(src / "episode_2.hdf5", raw / "episode_2.hdf5")
    report = convert(cfg(raw, root))
    assert [e["name"] for e in report.converted] == ["episode_2.hdf5"]
    check(lines(root), 3)
    assert (root / EPISODES_FILE).read_bytes().startswith(first)
    assert not list((root / "meta").glob("*.tmp"))  # written by rename


@pytest.mark.e2e
def test_records_lost_after_a_commit_are_rewritten_from_the_journal(hand_raw, hand_converted, tmp_path):
    """As if the run were killed between a commit and the rewrite of the records: the next run
    (nothing left to convert) puts them back from the journal. A real recording's are null."""
    root = tmp_path / "ds"
    shutil.copytree(hand_converted, root)
    full = (root / EPISODES_FILE).read_text()
    (root / EPISODES_FILE).write_text(full.splitlines()[0] + "\n")
    report = convert(cfg(hand_raw, root))
    assert report.converted == [] and (root / EPISODES_FILE).read_text() == full
    records = lines(root)
    assert [r["outcome"] for r in records] == ["broken", "success", "success", None]
    assert [r["success"] for r in records] == [False, True, True, None]
    assert records[0]["hidden"] == {"break_force_n": 4.5} and records[0]["seed"] == 11
    assert records[3]["perturbation"] is None and records[3]["seed"] is None


def test_the_v21_export_carries_the_records(hand_raw, tmp_path):
    root = tmp_path / "v21"
    convert(cfg(hand_raw, root, format="v2.1", verify=False))
    assert [r["outcome"] for r in lines(root)] == ["broken", "success", "success", None]


def test_the_dataset_card_counts_the_outcomes(hand_converted):
    from dataset_tools.hub import card_description

    card = card_description(hand_converted)
    assert "- Outcomes (episodes): broken 1, success 2;" in card and EPISODES_FILE in card


# ---------------------------------------------------------------- goal picker


def test_choose_goal_episode_hand_computed():
    rec = [
        {"episode_index": i, "outcome": o} for i, o in enumerate(["broken", "missed", "success", "success"])
    ]
    pick = choose_goal_episode(rec, 4)
    assert (pick.episode, pick.warn) == (2, False)
    assert "first successful" in pick.reason and "broken 1, missed 1" in pick.reason
    assert choose_goal_episode(rec[::-1], 4).episode == 2  # by index, not by line order
    none = choose_goal_episode([], 4)  # no records: episode 0, as before
    assert (none.episode, none.warn) == (0, False) and "records no outcomes" in none.reason
    nulls = choose_goal_episode([{"episode_index": i, "outcome": None} for i in range(4)], 4)
    assert (nulls.episode, nulls.warn) == (0, False)
    failed = choose_goal_episode([{"episode_index": 0, "outcome": "dropped"}], 1)
    assert (failed.episode, failed.warn) == (0, True) and "dropped 1" in failed.reason
    stale = choose_goal_episode(rec, 3)  # the dataset has 3 episodes, the records 4
    assert (stale.episode, stale.warn) == (0, True)
    # A successful play (exploration) episode is not a demonstration: never the goal.
    played = [dict(r, perturbation="play" if r["episode_index"] == 2 else None) for r in rec]
    assert choose_goal_episode(played, 4).episode == 3


def test_records_without_episode_index_count_by_line(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / EPISODES_FILE).write_text('{"outcome": "jammed"}\n\n{"outcome": "success"}\n')
    assert [(r["episode_index"], r["outcome"]) for r in episode_records(tmp_path)] == [
        (0, "jammed"),
        (1, "success"),
    ]


def _last_state(root: Path, episode: int) -> torch.Tensor:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("t/outcomes", root=root, episodes=[episode])
    return ds[ds.num_frames - 1][F.STATE_KEY]


@pytest.mark.e2e
def test_goal_from_dataset_takes_the_first_successful_episode(hand_converted, caplog):
    want = {e: _last_state(hand_converted, e) for e in (0, 1)}
    assert not torch.equal(want[0], want[1])
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld.goals"):
        goal = goal_from_dataset(
            repo_id="t/outcomes", root=hand_converted, episode=None, frame=-1, keys=[F.STATE_KEY]
        )
    assert torch.equal(goal[F.STATE_KEY], want[1])
    assert "Planning goal: episode 1 " in caplog.text and "first successful" in caplog.text
    given = goal_from_dataset(
        repo_id="t/outcomes", root=hand_converted, episode=0, frame=-1, keys=[F.STATE_KEY]
    )
    assert torch.equal(given[F.STATE_KEY], want[0])  # an explicit episode wins


@pytest.fixture(scope="module")
def tiny_ds(tmp_path_factory) -> Path:
    """A LeRobot dataset in the policy's tiny layout, three episodes, without records."""
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny") / "ds", episodes=3, frames=6)


def _goal_visual(root: Path, goal_episode: int | None) -> tuple[torch.Tensor, FeelWorldPolicy]:
    torch.manual_seed(0)
    policy = FeelWorldPolicy(tiny_config(goal_dataset_root=str(root), goal_episode=goal_episode)).eval()
    policy._ensure_goal()  # what select_action does first, when no goal was set
    return policy.goal.get().visual.clone(), policy


def _visual_of_last_frame(policy: FeelWorldPolicy, root: Path, episode: int) -> torch.Tensor:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/tiny_feelworld", root=root, episodes=[episode])
    last = ds[ds.num_frames - 1]
    with torch.no_grad():
        return policy.world.encode_latents({k: last[k].unsqueeze(0) for k in policy.goal_keys})[
            F.VISUAL_LATENT_KEY
        ][0]


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_the_policy_chooses_the_goal_episode_when_none_is_given(tiny_ds, tmp_path):
    # Without records: episode 0, as before.
    got, policy = _goal_visual(tiny_ds, None)
    assert torch.allclose(got, _visual_of_last_frame(policy, tiny_ds, 0), atol=1e-6)
    # With records in which episode 0 failed: the first successful one, episode 2.
    root = tmp_path / "ds"
    shutil.copytree(tiny_ds, root)
    outcomes = ["dropped", "missed", "success"]
    (root / EPISODES_FILE).write_text(
        "".join(json.dumps({"episode_index": i, "outcome": o}) + "\n" for i, o in enumerate(outcomes))
    )
    got, policy = _goal_visual(root, None)
    want = {e: _visual_of_last_frame(policy, root, e) for e in (0, 1, 2)}
    assert not torch.allclose(want[0], want[2], atol=1e-3)
    assert torch.allclose(got, want[2], atol=1e-6)
    got, _ = _goal_visual(root, 1)  # --policy.goal_episode=1 wins
    assert torch.allclose(got, want[1], atol=1e-6)
    got, _ = _goal_visual(root, 0)  # so does an explicit 0, which the old default could not tell apart
    assert torch.allclose(got, want[0], atol=1e-6)


def test_goal_episode_default_is_none_and_survives_save_and_load(tmp_path):
    assert FeelWorldConfig.__dataclass_fields__["goal_episode"].default is None
    with pytest.raises(ValueError, match="goal_episode must be an episode index >= 0"):
        tiny_config(goal_episode=-1)
    for value in (None, 0, 2):
        out = tmp_path / f"cfg_{value}"
        out.mkdir()
        tiny_config(goal_episode=value)._save_pretrained(out)
        assert FeelWorldConfig.from_pretrained(out).goal_episode == value


# ---------------------------------------------------------------- viz


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_viz_title_shows_outcome_and_perturbation(hand_converted, tmp_path):
    from PIL import Image

    ep = viz.load_episode("t/outcomes", hand_converted, 0)
    assert (ep["outcome"], ep["perturbation"]) == ("broken", "strong")
    png = tmp_path / "sheet.png"
    viz.main(
        ["--repo-id", "t/outcomes", "--root", str(hand_converted), "--png", str(png), "--png-frames", "2"]
    )
    title = Image.open(png).info["Title"]
    assert "episode 0" in title and "outcome broken" in title and "perturbation strong" in title
    real = tmp_path / "real.png"
    viz.main(["--repo-id", "t/outcomes", "--root", str(hand_converted), "--episode", "3", "--png", str(real)])
    assert "outcome not recorded" in Image.open(real).info["Title"]  # a real recording's outcome is unknown
    assert np.asarray(Image.open(png)).shape[0] > 300
