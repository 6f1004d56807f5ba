"""End to end on the `imeta_y1` sim backend with the real command lines:

1. `feelworld-record` and stock `lerobot-record` record two demonstrations each with the scripted
   teleoperator;
2. stock `lerobot-train --policy.type=feelworld` trains a `tiny` policy for two steps on the first,
   and on the stock recorder's dataset as it is (the folded state split by the pre-processor);
3. stock `lerobot-rollout --strategy.type=episodic` runs one short episode with it (the folded
   state is split back by the pre-processor), and `feelworld-record --policy.path` records one
   rollout with the planner fields;
4. every dataset is reopened with `LeRobotDataset` and checked against the twin: the recorded
   actions are replayed on a fresh robot with the same seed, and state, tactile, contact, slip
   and the success flag must equal what the twin produces, bit for bit; images above 25 dB PSNR
   (video is lossy); the stock datasets' folded `observation.state` too;
5. a recorded dataset pushes to the Hub (HfApi recorded, nothing uploaded).
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401

pytest.importorskip("mujoco")

from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

from dataset_tools.record import HELD_KEY, PLANNER_KEYS, REPLANNED_KEY, SUCCESS_KEY, contract_observation  # noqa: E402
from lerobot_feelworld import features as F  # noqa: E402
from lerobot_feelworld.robots.imeta_y1 import ImetaY1, ImetaY1Config  # noqa: E402
from lerobot_feelworld.robots.imeta_y1.imeta_y1 import flat_state_layout  # noqa: E402
from lerobot_feelworld.video import video_backend  # noqa: E402

from helpers import BIN, CONTRACT_KEYS, run_logged, tiny_train_flags

pytestmark = pytest.mark.e2e

SIZE = 32
GRID = [4, 8]
N = 32
CAMS = ["cam_high", "cam_right_wrist"]
ROBOT = [
    "--robot.type=imeta_y1",
    "--robot.backend=sim",
    "--robot.task=chip",
    f"--robot.image_height={SIZE}",
    f"--robot.image_width={SIZE}",
    f"--robot.tactile_grid=[{GRID[0]},{GRID[1]}]",
]
DATASET = [
    "--dataset.fps=6",
    "--dataset.push_to_hub=false",
    "--dataset.single_task=pick up the chip",
    "--dataset.rgb_encoder.vcodec=h264",
]


def _dataset(name: str, root: Path, episodes: int, seconds: int) -> list[str]:
    """Where and how much a recorder records: `episodes` of `seconds` into `root` (repo local/<name>)."""
    return [
        f"--dataset.repo_id=local/{name}",
        f"--dataset.root={root}",
        f"--dataset.num_episodes={episodes}",
        f"--dataset.episode_time_s={seconds}",
        *DATASET,
    ]


PLAN = ["--policy.device=cpu", "--policy.cem_samples=8", "--policy.cem_iterations=1"]
PSNR_DB = 25.0  # h264 on 32 x 32 images: about 30 dB seen


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("robot_e2e")


@pytest.fixture(scope="module")
def demos(work):
    root = work / "demos"
    run_logged(
        [
            sys.executable,
            "-m",
            "dataset_tools.record",
            *ROBOT,
            "--teleop.type=imeta_y1_scripted",
            *_dataset("chip_demos", root, episodes=2, seconds=8),
            "--progress=false",
        ],
        work / "demos.log",
    )
    return root


@pytest.fixture(scope="module")
def checkpoint(work, demos):
    out = work / "train"
    flags = tiny_train_flags("local/chip_demos", demos, out)
    cameras = f"--policy.cameras={json.dumps(CAMS)}"
    cem = ["--policy.cem_samples=8", "--policy.cem_elites=4", "--policy.cem_iterations=1"]
    run_logged([str(BIN / "lerobot-train"), *flags, cameras, *cem], work / "train.log")
    return out / "checkpoints" / "last" / "pretrained_model"


def _reopen(name: str, root: Path) -> LeRobotDataset:
    return LeRobotDataset(f"local/{name}", root=root, video_backend=video_backend())


def _episodes(ds: LeRobotDataset) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for i in range(len(ds)):
        item = ds[i]
        out.setdefault(int(item["episode_index"]), []).append(item)
    return out


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def _replay(frames: list[dict], seed: int, check) -> str:
    """Replay the recorded actions on a fresh sim robot; `check(i, frame, contract, obs)` per frame."""
    r = ImetaY1(
        ImetaY1Config(image_height=SIZE, image_width=SIZE, tactile_grid=GRID, planner_deadline_s=None)
    )
    r.connect()
    try:
        r.reset_scene(seed=seed)
        for i, frame in enumerate(frames):
            obs = r.get_observation()
            check(i, frame, contract_observation(r, obs), obs)
            if HELD_KEY in frame and float(frame[HELD_KEY].reshape(-1)[0]) == 1.0:
                r.hold()  # the recording robot held here (deadline missed)
            else:
                r.send_action(dict(zip(F.JOINT_NAMES, frame[F.ACTION_KEY].tolist(), strict=True)))
            if SUCCESS_KEY in frame:
                assert bool(frame[SUCCESS_KEY].reshape(-1)[0]) == (r.backend.sim.outcome() == "success"), i
        return r.backend.sim.outcome()
    finally:
        r.disconnect()


def _check_contract(i, frame, want, obs):
    for key in CONTRACT_KEYS:
        got = frame[key].numpy()
        if F.is_tactile_key(key):
            got = F.as_points(got, np.shape(want[key])[0])  # the flat storage, point-major
        np.testing.assert_array_equal(got, want[key], err_msg=f"frame {i} {key}")
    for cam in CAMS:
        img = (frame[F.image_key(cam)].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        assert _psnr(img, want[F.image_key(cam)]) > PSNR_DB, (i, cam)


def _check_folded(names: list[str]):
    """A `_replay` check: the stock recorder's folded `observation.state` equals the robot's floats."""

    def check(i, frame, want, obs):
        folded = np.array([obs[k] for k in names], np.float32)
        np.testing.assert_array_equal(frame[F.STATE_KEY].numpy(), folded, err_msg=f"frame {i}")

    return check


def _policy_flags(checkpoint: Path, demos: Path) -> list[str]:
    """The sim robot driven by the checkpoint, its goal from the recorded demos."""
    return [
        *ROBOT,
        f"--policy.path={checkpoint}",
        *PLAN,
        f"--policy.goal_dataset_root={demos}",
        "--policy.goal_dataset_repo_id=local/chip_demos",
    ]


def test_feelworld_record_demos_reopen_equal_to_the_twin(demos):
    ds = _reopen("chip_demos", demos)
    assert ds.meta.total_episodes == 2 and ds.meta.total_frames == 2 * 48
    # feelworld-record's default storage is flat: (3N,) = x0, y0, z0, x1, ..., [N, 3] in the names
    assert ds.features[F.tactile_key("left_finger")]["shape"] == (3 * N,)
    assert ds.features[F.tactile_key("left_finger")]["names"] == {F.TACTILE_POINTS_NAME: [N, 3]}
    records = [json.loads(x) for x in (demos / "meta" / "feelworld_episodes.jsonl").read_text().splitlines()]
    for ep, frames in _episodes(ds).items():
        outcome = _replay(frames, records[ep]["seed"], _check_contract)
        assert outcome == records[ep]["outcome"]
    # The pads touched the chip in these demos: the tactile comparison is not of flat grids only.
    assert any(float(f[F.CONTACT_KEY].reshape(-1)[0]) == 1.0 for f in (ds[i] for i in range(len(ds))))


@pytest.fixture(scope="module")
def stock_demos(work):
    """Two demonstrations recorded by stock `lerobot-record` (tactile folded into the state)."""
    root = work / "stock_demos"
    run_logged(
        [
            str(BIN / "lerobot-record"),
            *ROBOT,
            "--teleop.type=imeta_y1_scripted",
            "--teleop.episode_steps=12",
            *_dataset("stock_demos", root, episodes=2, seconds=2),
            "--dataset.reset_time_s=0",
            "--dataset.no_stamp=true",
            "--play_sounds=false",
            "--robot.planner_deadline_s=5",
        ],
        work / "stock_demos.log",
    )
    return root


def test_stock_lerobot_record_with_the_scripted_teleop(stock_demos):
    ds = _reopen("stock_demos", stock_demos)
    assert ds.meta.total_episodes == 2
    names = ds.features[F.STATE_KEY]["names"]
    assert names == flat_state_layout(list(F.DEFAULT_TACTILE_SENSORS), N)
    frames = _episodes(ds)[0]

    _replay(frames, 0, _check_folded(names))


def test_stock_recorded_dataset_trains_as_it_is(work, stock_demos):
    """Stock `lerobot-train --policy.type=feelworld` on the stock recorder's folded dataset: the
    checkpoint's inputs are the contract's, its normaliser holds the joints' statistics, and its
    pre-processor splits a folded state again (what `lerobot-rollout` sends)."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

    out = work / "train_stock"
    flags = tiny_train_flags("local/stock_demos", stock_demos, out)
    log = run_logged(
        [str(BIN / "lerobot-train"), *flags, f"--policy.cameras={json.dumps(CAMS)}"], work / "train_stock.log"
    )
    assert "holds the tactile data folded in" in log
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    cfg = FeelWorldConfig.from_pretrained(ckpt)
    assert tuple(cfg.input_features[F.STATE_KEY].shape) == (7,)
    assert {k for k in cfg.input_features if F.is_tactile_key(k)} == {
        F.tactile_key(s) for s in F.DEFAULT_TACTILE_SENSORS
    }
    pre, _ = make_pre_post_processors(cfg, pretrained_path=str(ckpt))
    ds = _reopen("stock_demos", stock_demos)
    mean = np.asarray(ds.meta.stats[F.STATE_KEY]["mean"], np.float32)
    norm = next(s for s in pre.steps if type(s).__name__ == "NormalizerProcessorStep")
    np.testing.assert_allclose(norm.state_dict()[f"{F.STATE_KEY}.mean"].numpy(), mean[:7], rtol=1e-6)
    item = ds[5]
    got = pre({k: v for k, v in item.items() if k.startswith("observation.")})
    names = ds.features[F.STATE_KEY]["names"]
    s = F.DEFAULT_TACTILE_SENSORS[1]
    idx = [names.index(n) for n in F.folded_tactile_names(s, N)]
    np.testing.assert_array_equal(
        got[F.tactile_key(s)].reshape(N, 3).numpy(), item[F.STATE_KEY][idx].reshape(N, 3).numpy()
    )
    assert got[F.CONTACT_KEY].item() == item[F.STATE_KEY][names.index("contact.pos")].item()


def test_lerobot_rollout_one_episode(work, demos, checkpoint):
    root = work / "rollout_stock"
    log = run_logged(
        [
            str(BIN / "lerobot-rollout"),
            *_policy_flags(checkpoint, demos),
            "--robot.planner_deadline_s=60",
            "--strategy.type=episodic",
            *_dataset("rollout_chip", root, episodes=1, seconds=6),
            "--dataset.no_stamp=true",
            "--fps=6",
            "--play_sounds=false",
            "--return_to_initial_position=false",
        ],
        work / "rollout_stock.log",
    )
    ds = _reopen("rollout_chip", root)
    assert ds.meta.total_episodes == 1 and ds.meta.total_frames >= 2
    acts = np.stack([ds[i][F.ACTION_KEY].numpy() for i in range(len(ds))])
    assert np.all(np.isfinite(acts))
    assert np.all(acts >= np.asarray(F.IMETA_Y1_ACTION_LOW) - 1e-5)
    assert np.all(acts <= np.asarray(F.IMETA_Y1_ACTION_HIGH) + 1e-5)
    assert "0 refused" in log and "deadline misses" in log
    names = ds.features[F.STATE_KEY]["names"]

    _replay(_episodes(ds)[0], 0, _check_folded(names))  # the rollout's scene is the connect scene (seed 0)


def test_feelworld_record_rollout_with_planner_fields(work, demos, checkpoint):
    root = work / "rollout_fw"
    run_logged(
        [
            sys.executable,
            "-m",
            "dataset_tools.record",
            *_policy_flags(checkpoint, demos),
            *_dataset("rollout_fw", root, episodes=1, seconds=1),
            "--progress=false",
            "--robot.planner_deadline_s=60",
        ],
        work / "rollout_fw.log",
    )
    ds = _reopen("rollout_fw", root)
    assert ds.meta.total_frames == 6
    frames = _episodes(ds)[0]
    replanned = [float(f[REPLANNED_KEY].reshape(-1)[0]) for f in frames]
    assert replanned[0] == 1.0 and 0.0 in replanned  # a plan every n_action_steps frames
    for f in frames:
        for key in PLANNER_KEYS:
            assert np.isfinite(f[key].numpy()).all(), key
    record = json.loads((root / "meta" / "feelworld_episodes.jsonl").read_text().splitlines()[0])
    assert record["outcome"] == _replay(frames, record["seed"], _check_contract)


def test_recorded_demos_push_to_the_hub(demos, monkeypatch):
    """The recorder's push (LeRobot's `push_to_hub`, HfApi recorded, nothing uploaded): the data,
    the episode records, not the writer's journal; the card says the episodes come from the twin."""
    from huggingface_hub import repocard
    from lerobot.datasets import lerobot_dataset

    from dataset_tools.record import push_recorded

    calls, cards = [], []

    class Api:
        def __init__(self, *a, **k):
            pass

        def __getattr__(self, name):
            return lambda *a, **kw: calls.append((name, kw))

    monkeypatch.setattr(lerobot_dataset, "HfApi", Api)
    monkeypatch.setattr(repocard.RepoCard, "push_to_hub", lambda self, **kw: cards.append(str(self)))
    push_recorded(demos, "me/chip_demos")
    upload = dict(calls)["upload_folder"]
    assert upload["repo_id"] == "me/chip_demos" and "meta/" in upload["allow_patterns"]
    assert not any(p.startswith(".feelworld") for p in upload["allow_patterns"])
    assert "simulation" in cards[0] and "tactile" in cards[0] and "feelworld-record" in cards[0]
