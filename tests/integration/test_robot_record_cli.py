"""`feelworld-record` without running episodes: its schema (the contract plus outcome and
planner fields, both tactile storage forms) and its one-line command-line errors."""

import subprocess
import sys

import pytest

import lerobot_policy_feelworld  # noqa: F401
from dataset_tools.record import HELD_KEY, PLANNER_KEYS, REPLANNED_KEY, SUCCESS_KEY, record_features
from lerobot_feelworld import features as F
from lerobot_feelworld.robots.imeta_y1 import ImetaY1, ImetaY1Config


@pytest.mark.parametrize("storage", ["points", "flat"])
def test_schema_is_the_contract_plus_outcome_and_planner(storage):
    r = ImetaY1(ImetaY1Config(image_height=24, image_width=32, tactile_grid=[2, 3]))
    feats = record_features(r, use_videos=True, tactile_storage=storage, with_policy=True)
    contract = F.build_features(
        {"cam_high": (24, 32), "cam_right_wrist": (24, 32)},
        {"left_finger": 6, "right_finger": 6},
        tactile_storage=storage,
    )
    assert {k: feats[k] for k in contract} == contract
    assert set(feats) - set(contract) == {SUCCESS_KEY, HELD_KEY, REPLANNED_KEY, *PLANNER_KEYS}
    assert not set(PLANNER_KEYS) & set(
        record_features(r, use_videos=True, tactile_storage=storage, with_policy=False)
    )


def test_entry_point_declared():
    text = open("pyproject.toml").read()
    assert 'feelworld-record = "dataset_tools.record:main"' in text


@pytest.mark.e2e
def test_bad_flags_one_line(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "dataset_tools.record",
        "--robot.type=imeta_y1",
        "--dataset.repo_id=local/x",
        f"--dataset.root={tmp_path / 'x'}",
        "--dataset.fps=6",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "needs exactly one of --teleop.type" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("feelworld-record: error:")


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"tactile_storage": "cube"}, "--tactile_storage must be one of"),
        ({"episode_time_s": 0.1}, "need >= 2"),
    ],
)
def test_bad_values_refused_before_the_robot_moves(tmp_path, kw, message):
    from lerobot.configs.dataset import DatasetRecordConfig

    from dataset_tools.record import FeelWorldRecordConfig, record
    from lerobot_feelworld.teleoperators import ImetaY1ScriptedConfig

    ds = DatasetRecordConfig(
        repo_id="local/x", root=tmp_path / "x", fps=6, episode_time_s=kw.pop("episode_time_s", 2)
    )
    cfg = FeelWorldRecordConfig(robot=ImetaY1Config(), dataset=ds, teleop=ImetaY1ScriptedConfig(), **kw)
    with pytest.raises(ValueError, match=message):
        record(cfg)
    assert not (tmp_path / "x").exists()
