"""End-to-end conversion through LeRobot's writer: CLI, downsampling, rerun/resume, interrupts,
--skip-bad, --vision-only and the v2.1 export read back by LeRobot's own v2.1 -> v3.0 converter.

Tiny data: 60 raw frames (2 s) per episode, 64x48 images, 64-point clouds, h264 video.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from dataset_tools import convert as conv
from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.errors import RawDataError
from dataset_tools.imeta_hdf5 import ImetaHdf5Reader
from dataset_tools.journal import Journal
from dataset_tools.synth import SynthConfig, generate
from lerobot_feelworld.features import ACTION_KEY, CONTACT_KEY, SLIP_KEY, STATE_KEY, image_key, tactile_key
from lerobot_feelworld.video import video_backend

from raw_files import bad_jpeg, nan_points, write_official

CAMS = ("cam_high", "cam_left_wrist")
SYNTH = SynthConfig(frames=60, height=48, width=64, points=64, cameras=CAMS, slip_prob=1.0)
FAST = ["--vcodec", "h264", "--no-progress"]


def lerobot(root: Path, repo_id: str = "test/feelworld"):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root, video_backend=video_backend())


def column(ds, key) -> np.ndarray:
    return np.stack([np.asarray(x) for x in ds.hf_dataset[key]])


def cfg(raw: Path, root: Path, **kw) -> ConvertConfig:
    return ConvertConfig(
        raw_dir=raw, repo_id="test/feelworld", root=root, vcodec="h264", progress=False, **kw
    )


@pytest.fixture(scope="module")
def raw_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("raw")
    generate(d, 3, SYNTH)
    return d


@pytest.fixture(scope="module")
def converted(raw_dir, tmp_path_factory):
    """The three episodes converted once through the console script's main()."""
    root = tmp_path_factory.mktemp("out") / "ds"
    import io
    from contextlib import redirect_stdout

    buf = io.StringIO()
    with redirect_stdout(buf):
        conv.main(["--raw-dir", str(raw_dir), "--repo-id", "test/feelworld", "--root", str(root), *FAST])
    return root, buf.getvalue()


@pytest.mark.e2e
def test_cli_converts_at_6fps_with_label_stats(raw_dir, converted):
    root, out = converted
    assert "3 episodes, 36 frames" in out
    assert "before (raw)" in out and "after" in out and "slip share" in out
    ds = lerobot(root)
    assert ds.fps == 6 and ds.num_episodes == 3 and ds.num_frames == 36
    # The default tactile storage is flat, (3N,) = x0, y0, z0, x1, ..., its names holding [N, 3].
    assert ds.meta.features[tactile_key("left_finger")]["shape"] == (192,)
    assert ds.meta.features[tactile_key("left_finger")]["names"] == {"points_xyz_mm": [64, 3]}
    assert ds.meta.features[image_key("cam_high")]["shape"] == (48, 64, 3)

    reader = ImetaHdf5Reader()
    state, tac, contact, slip = column(ds, STATE_KEY), column(ds, tactile_key("right_finger")), [], []
    offset = 0
    for i, path in enumerate(reader.list_episodes(raw_dir)):
        raw = reader.read(path)
        sl = slice(offset, offset + 12)
        # state and tactile at the kept frames, bit for bit (tactile is stored losslessly)
        np.testing.assert_array_equal(state[sl], raw.state[::5])
        np.testing.assert_array_equal(tac[sl].reshape(-1, 64, 3), raw.tactile["right_finger"].points[::5])
        np.testing.assert_array_equal(column(ds, ACTION_KEY)[sl], raw.action[4::5])
        t = raw.tactile
        want_contact = (t["left_finger"].contact | t["right_finger"].contact)[::5]
        want_slip = (t["left_finger"].slip | t["right_finger"].slip).reshape(12, 5).any(axis=1)
        np.testing.assert_array_equal(column(ds, CONTACT_KEY)[sl].reshape(-1), want_contact)
        np.testing.assert_array_equal(column(ds, SLIP_KEY)[sl].reshape(-1), want_slip)
        contact.append(want_contact.sum())
        slip.append(want_slip.sum())
        # the video decodes back to the camera image at the kept frame
        item = ds[offset + 7]
        img = raw.cameras["cam_high"].decode(35).astype(np.float32) / 255
        assert np.abs(item[image_key("cam_high")].numpy().transpose(1, 2, 0) - img).mean() < 0.05
        assert int(item["episode_index"]) == i
        offset += 12
    assert sum(slip) >= 3  # every synthetic episode slips; each slip survives downsampling
    state_json = Journal.load(root).state
    assert [e["labels_out"]["slip_frames"] for e in state_json["episodes"]] == slip


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_rerun_skips_finished_and_converts_new_episodes(raw_dir, tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    for p in sorted(raw_dir.glob("*.hdf5"))[:2]:
        shutil.copy(p, raw / p.name)
    root = tmp_path / "ds"
    r1 = convert(cfg(raw, root))
    assert (len(r1.converted), r1.episodes) == (2, 2)
    r2 = convert(cfg(raw, root))
    assert (len(r2.converted), r2.already_done, r2.episodes) == (0, 2, 2)
    shutil.copy(raw_dir / "episode_2.hdf5", raw / "episode_2.hdf5")
    r3 = convert(cfg(raw, root, commit_every=1))
    assert [e["name"] for e in r3.converted] == ["episode_2.hdf5"]
    assert r3.verification["episodes"] == 3 and r3.verification["frames"] == 36
    ds = lerobot(root)
    assert column(ds, "episode_index").tolist() == sorted(column(ds, "episode_index").tolist())
    assert column(ds, "index").tolist() == list(range(36))
    with pytest.raises(ValueError, match="fps: dataset has 6, this run asks for 10"):
        convert(cfg(raw, root, fps=10))


def test_existing_foreign_root_is_refused(raw_dir, tmp_path):
    root = tmp_path / "ds"
    root.mkdir()
    (root / "my_file.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not written by feelworld-convert"):
        convert(cfg(raw_dir, root))
    assert (root / "my_file.txt").read_text() == "keep me"


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_killed_inside_save_episode_leaves_nothing_half_written(raw_dir, converted, tmp_path):
    """SIGKILL after the second episode's data rows are written, before its video and index."""
    root = tmp_path / "ds"
    script = textwrap.dedent(
        f"""
        import os, signal
        from lerobot.datasets import dataset_writer
        from dataset_tools.convert import ConvertConfig, convert
        calls = []
        orig = dataset_writer.DatasetWriter._save_episode_video
        def killer(self, *a, **k):
            calls.append(1)
            if len(calls) > {len(CAMS)}:  # second episode: data parquet written, then the process dies
                os.kill(os.getpid(), signal.SIGKILL)
            return orig(self, *a, **k)
        dataset_writer.DatasetWriter._save_episode_video = killer
        convert(ConvertConfig(raw_dir={str(raw_dir)!r}, repo_id="test/feelworld", root={str(root)!r},
                              vcodec="h264", progress=False, commit_every=1))
        """
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, timeout=300)
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    # The dataset on disk is inconsistent now (info.json counts the half-saved episode) ...
    assert Journal.load(root).state["episodes"][-1]["name"] == "episode_0.hdf5"
    # ... and the next run rolls back to the last commit and finishes.
    report = convert(cfg(raw_dir, root))
    assert [e["name"] for e in report.converted] == ["episode_1.hdf5", "episode_2.hdf5"]
    ds, ref = lerobot(root), lerobot(converted[0])
    assert ds.num_episodes == 3 and ds.num_frames == ref.num_frames
    for key in (STATE_KEY, tactile_key("left_finger"), SLIP_KEY, "index", "episode_index"):
        np.testing.assert_array_equal(column(ds, key), column(ref, key))
    assert not any(p.name.startswith("tmp") for p in root.iterdir())


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_interrupt_while_adding_frames_keeps_saved_episodes(raw_dir, tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "ds"
    orig = LeRobotDataset.add_frame
    calls = []

    def add_frame(self, frame):
        calls.append(1)
        if len(calls) == 12 + 4:  # 4 frames into the second episode
            raise KeyboardInterrupt
        return orig(self, frame)

    monkeypatch.setattr(LeRobotDataset, "add_frame", add_frame)
    with pytest.raises(KeyboardInterrupt):
        convert(cfg(raw_dir, root))
    monkeypatch.setattr(LeRobotDataset, "add_frame", orig)
    ds = lerobot(root)  # valid as it stands: one whole episode, no partial one
    assert ds.num_episodes == 1 and ds.num_frames == 12
    assert not (root / "images").exists() or not any((root / "images").rglob("*.png"))
    report = convert(cfg(raw_dir, root))
    assert report.already_done == 1 and report.episodes == 3


def _bad_raw(raw_dir: Path, tmp_path: Path) -> Path:
    raw = tmp_path / "raw"
    raw.mkdir()
    for i, p in enumerate(sorted(raw_dir.glob("*.hdf5"))):
        shutil.copy(p, raw / f"episode_{2 * i}.hdf5")
    shutil.copy(raw / "episode_0.hdf5", raw / "episode_1.hdf5")
    with h5py.File(raw / "episode_1.hdf5", "a") as f:
        nan_points(f)
    shutil.copy(raw / "episode_0.hdf5", raw / "episode_3.hdf5")
    with h5py.File(raw / "episode_3.hdf5", "a") as f:
        bad_jpeg(f)
    (raw / "episode_5.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)  # truncated after the signature
    return raw


@pytest.mark.e2e
def test_bad_episode_stops_the_run_but_loses_nothing_then_skip_bad(raw_dir, tmp_path, capsys):
    raw = _bad_raw(raw_dir, tmp_path)
    root = tmp_path / "ds"
    with pytest.raises(RawDataError) as e:
        convert(cfg(raw, root))
    assert "episode_1.hdf5" in str(e.value) and "/observation/tactile/left_finger/points" in str(e.value)
    assert lerobot(root).num_episodes == 1  # episode_0 was converted before the bad one and is kept

    conv.main(
        ["--raw-dir", str(raw), "--repo-id", "test/feelworld", "--root", str(root), "--skip-bad", *FAST]
    )
    out = capsys.readouterr().out
    assert "3 skipped" in out
    for name, field in [
        ("episode_1.hdf5", "points"),
        ("episode_3.hdf5", "/observation/images/cam_left_wrist[5]"),
        ("episode_5.hdf5", "<file>"),
    ]:
        assert any(
            name in line and field in line for line in out.splitlines() if line.startswith("skipped")
        ), out
    ds = lerobot(root)
    assert ds.num_episodes == 3 and ds.num_frames == 36
    skipped = Journal.load(root).state["skipped"]
    assert sorted(Path(s["source"]).name for s in skipped) == [
        "episode_1.hdf5",
        "episode_3.hdf5",
        "episode_5.hdf5",
    ]


@pytest.mark.e2e
def test_vision_only_conversion_of_official_files(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    for i in range(2):
        write_official(raw / f"episode_{i}.hdf5", T=30)
    with pytest.raises(SystemExit, match="--vision-only"):
        conv.main(
            ["--raw-dir", str(raw), "--repo-id", "test/feelworld", "--root", str(tmp_path / "a"), *FAST]
        )
    report = convert(cfg(raw, tmp_path / "b", vision_only=True, workers=2, resize=(24, 32)))
    ds = lerobot(tmp_path / "b")
    assert ds.num_episodes == 2 and ds.num_frames == 12
    assert CONTACT_KEY not in ds.meta.features and not any("tactile" in k for k in ds.meta.features)
    assert ds[0][image_key("cam_high")].shape == (3, 24, 32)
    assert report.labels_raw == {}
    # The card describes what the dataset holds: no tactile claims, tags or sections.
    from dataset_tools.hub import card_description, card_tags, origins

    card = card_description(tmp_path / "b")
    assert "without tactile data" in card and "recorded on a real Imeta-Y1 robot" in card
    for claim in (
        "Visuo-tactile",
        "DM (Daimon)",
        "Tactile extension",
        "Label statistics",
        "observation.tactile",
    ):
        assert claim not in card, claim
    tags = card_tags(ds.meta.features, origins(tmp_path / "b"))
    assert "tactile" not in tags and "visuo-tactile" not in tags and "synthetic" not in tags


@pytest.mark.e2e
def test_v21_export_is_accepted_by_lerobot_v21_to_v30(raw_dir, converted, tmp_path):
    from lerobot.scripts.convert_dataset_v21_to_v30 import convert_dataset

    raw = tmp_path / "raw"
    raw.mkdir()
    for p in sorted(raw_dir.glob("*.hdf5"))[:2]:
        shutil.copy(p, raw / p.name)
    v21 = tmp_path / "ds_v21"
    conv.main(
        ["--raw-dir", str(raw), "--repo-id", "test/feelworld", "--root", str(v21), "--format", "v2.1", *FAST]
    )
    import json

    info = json.loads((v21 / "meta/info.json").read_text())
    assert info["codebase_version"] == "v2.1"
    assert (v21 / "data/chunk-000/episode_000001.parquet").is_file()
    assert (v21 / "videos/chunk-000/observation.images.cam_high/episode_000001.mp4").is_file()
    assert len((v21 / "meta/episodes.jsonl").read_text().splitlines()) == 2

    # LeRobot's own converter, called on a local folder (root given, push_to_hub off: no download).
    copy = tmp_path / "roundtrip"
    shutil.copytree(v21, copy)
    convert_dataset(repo_id="test/feelworld", root=copy, push_to_hub=False)
    back, ref = lerobot(copy), lerobot(converted[0])
    assert back.num_episodes == 2 and back.num_frames == 24
    for key in (STATE_KEY, ACTION_KEY, tactile_key("left_finger"), CONTACT_KEY, SLIP_KEY, "timestamp"):
        np.testing.assert_array_equal(column(back, key), column(ref, key)[:24])
    a, b = back[20], ref[20]
    assert (
        np.abs(a[image_key("cam_left_wrist")].numpy() - b[image_key("cam_left_wrist")].numpy()).mean() < 0.05
    )


class _RecordingHfApi:
    """Stands in for huggingface_hub.HfApi: records every call, uploads nothing."""

    calls: list[tuple[str, dict]] = []

    def __init__(self, *a, **k):
        pass

    def __getattr__(self, name):
        def record(*args, **kwargs):
            _RecordingHfApi.calls.append((name, kwargs))

        return record


@pytest.mark.e2e
def test_push_to_hub_uploads_dataset_files_and_card(raw_dir, converted, monkeypatch, capsys):
    from huggingface_hub import repocard
    from huggingface_hub.utils import filter_repo_objects
    from lerobot.datasets import lerobot_dataset

    root, _ = converted
    cards = []
    _RecordingHfApi.calls = []
    monkeypatch.setattr(lerobot_dataset, "HfApi", _RecordingHfApi)
    monkeypatch.setattr(repocard.RepoCard, "push_to_hub", lambda self, **kw: cards.append((str(self), kw)))
    conv.main(
        [
            "--raw-dir",
            str(raw_dir),
            "--repo-id",
            "test/feelworld",
            "--root",
            str(root),
            "--push-to-hub",
            "--license",
            "cc-by-4.0",
            "--paper-url",
            "https://arxiv.org/abs/0000.00000",
            "--citation",
            "@article{feelworld, title={FeelWorld}}",
            *FAST,
        ]
    )
    assert "pushed" in capsys.readouterr().out
    names = [c[0] for c in _RecordingHfApi.calls]
    assert names[:2] == ["create_repo", "upload_folder"] and "create_tag" in names
    upload = dict(_RecordingHfApi.calls)["upload_folder"]
    assert upload["repo_id"] == "test/feelworld" and Path(upload["folder_path"]) == root
    files = [p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()]
    sent = set(
        filter_repo_objects(
            files, allow_patterns=upload["allow_patterns"], ignore_patterns=upload["ignore_patterns"]
        )
    )
    assert sent == {f for f in files if not f.startswith(".feelworld_convert/")}
    assert {
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "data/chunk-000/file-000.parquet",
        "videos/observation.images.cam_high/chunk-000/file-000.mp4",
    } <= sent

    ((card, kw),) = cards
    assert kw["repo_id"] == "test/feelworld" and kw["repo_type"] == "dataset"
    for text in (
        "Imeta-Y1",
        "observation.tactile.left_finger",
        "(64, 3)",
        "mm",
        "Tactile extension",
        "Label statistics",
        "slip share",
        "observation.contact",
        "feelworld",
        "LeRobot",
        "synthetic: procedural scenes",
        "license: cc-by-4.0",
        "https://arxiv.org/abs/0000.00000",
        "@article{feelworld, title={FeelWorld}}",
        "- synthetic",
        "- visuo-tactile",
    ):
        assert text in card, text
    assert "recorded on a real" not in card
    ep = Journal.load(root).state["episodes"]
    slip_frames = sum(e["labels_out"]["slip_frames"] for e in ep)
    assert "| dataset (6 fps) | 36 |" in card and f"| {slip_frames} |" in card


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_latent_cache_resumable_and_policy_refuses_other_encoders(converted, tmp_path, monkeypatch):
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from dataset_tools.cache_latents import LATENT_CACHE_INFO, build_policy, cache_latents
    from lerobot_feelworld.features import VISUAL_LATENT_KEY, tactile_latent_key

    root = converted[0]
    src_meta = LeRobotDatasetMetadata("test/feelworld", root=root)
    policy = build_policy(src_meta.features, preset="tiny", cameras=list(CAMS))
    out = tmp_path / "cache"

    orig = LeRobotDataset.save_episode
    calls = []

    def save_episode(self, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # inside the second save: rolled back on the next run
        return orig(self, *a, **k)

    monkeypatch.setattr(LeRobotDataset, "save_episode", save_episode)
    with pytest.raises(KeyboardInterrupt):
        cache_latents("test/feelworld", root, out, policy, batch_size=5, commit_every=1, progress=False)
    monkeypatch.setattr(LeRobotDataset, "save_episode", orig)
    assert len(Journal.load(out).episodes) == 1
    res = cache_latents("test/feelworld", root, out, policy, batch_size=5, progress=False)
    assert (res["episodes"], res["cached_now"]) == (3, 2)

    cache = lerobot(out, "test/feelworld_latents")
    assert cache.num_frames == 36 and not any(k.startswith("observation.images") for k in cache.meta.features)
    src = lerobot(root)
    np.testing.assert_array_equal(column(cache, SLIP_KEY), column(src, SLIP_KEY))
    np.testing.assert_array_equal(column(cache, STATE_KEY), column(src, STATE_KEY))
    for i in (0, 17, 35):  # the cached latent is what the encoders give for that frame
        item = src[i]
        with torch.no_grad():
            want = policy.world.encode_latents(
                {
                    k: item[k][None]
                    for k in policy.camera_keys + [tactile_key("left_finger"), tactile_key("right_finger")]
                }
            )
        got = cache[i]
        torch.testing.assert_close(got[VISUAL_LATENT_KEY], want[VISUAL_LATENT_KEY][0], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(
            got[tactile_latent_key("left_finger")],
            want[tactile_latent_key("left_finger")][0],
            rtol=1e-4,
            atol=1e-5,
        )
    made = __import__("json").loads((out / "meta" / LATENT_CACHE_INFO).read_text())
    assert made["encoders"] == policy.world.fingerprint()

    # A policy trained on the cache: the same encoders are accepted, other ones refused.
    cache_meta = LeRobotDatasetMetadata("test/feelworld_latents", root=out)
    build_policy(cache_meta.features, preset="tiny", cameras=list(CAMS)).check_latent_cache(out)
    other = build_policy(cache_meta.features, preset="tiny", cameras=list(CAMS), encoder_seed=1)
    with pytest.raises(ValueError, match="latent cache"):
        other.check_latent_cache(out)
    with pytest.raises(ValueError, match="other encoders"):
        cache_latents(
            "test/feelworld",
            root,
            out,
            build_policy(src_meta.features, preset="tiny", cameras=list(CAMS), encoder_seed=1),
            progress=False,
        )


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_cache_latents_cli_pool_grid_reaches_the_encoder_and_its_record(converted, tmp_path):
    """`--visual-pool-grid` is the visual token grid of the cache: the tiny preset's 4x4 patch grid
    unpooled gives 16 tokens per view (its default 2x2 pool gives 4), and the record says so, so a
    policy at another grid refuses the cache."""
    import json

    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from dataset_tools import cache_latents as CLT
    from lerobot_feelworld.features import VISUAL_LATENT_KEY

    root = converted[0]
    base = ["--repo-id", "test/feelworld", "--root", str(root), "--preset", "tiny", "--cameras", ",".join(CAMS),
            "--no-progress"]  # fmt: skip
    shapes = {}
    for grid in (None, 4):
        out = tmp_path / f"cache_{grid}"
        CLT.main([*base, "--out-root", str(out), "--out-repo-id", f"test/c{grid}",
                  *(["--visual-pool-grid", str(grid)] if grid else [])])  # fmt: skip
        shapes[grid] = LeRobotDatasetMetadata(f"test/c{grid}", root=out).features[VISUAL_LATENT_KEY]["shape"]
        made = json.loads((out / "meta" / CLT.LATENT_CACHE_INFO).read_text())
        assert made["encoders"]["visual"]["pool_grid"] == (grid or 2)
    assert shapes[None][0] == len(CAMS) * 4 and shapes[4][0] == len(CAMS) * 16
    meta = LeRobotDatasetMetadata("test/c4", root=tmp_path / "cache_4")
    CLT.build_policy(meta.features, preset="tiny", cameras=list(CAMS), visual_pool_grid=4).check_latent_cache(
        tmp_path / "cache_4"
    )
    with pytest.raises(ValueError, match="the visual encoder gives"):  # the preset's 2x2 grid
        CLT.build_policy(meta.features, preset="tiny", cameras=list(CAMS))
    with pytest.raises(SystemExit):  # a checkpoint carries its own grid
        CLT.main([*base, "--out-root", str(tmp_path / "x"), "--policy-path", str(tmp_path), "--visual-pool-grid", "4"])  # fmt: skip


def test_eval_readers_give_points_from_the_flat_default(converted):
    """`feelworld-pretrain-tactile` and `feelworld-eval` read clouds (T, N, 3) from a default (flat)
    conversion, point-major as the raw file holds them."""
    import torch

    from lerobot_feelworld.eval import data as D
    from lerobot_feelworld.eval.pretrain_tactile import load_clouds

    root, _ = converted
    ds = lerobot(root)
    assert ds.meta.features[tactile_key("left_finger")]["shape"] == (192,)
    clouds, sensors = load_clouds(ds, [0])
    assert clouds.shape[1:] == (64, 3) and len(sensors) == 2
    col = D.columns(ds, [tactile_key("left_finger")])[tactile_key("left_finger")][0]
    flat = torch.as_tensor(np.stack(ds.hf_dataset.with_format("numpy")[tactile_key("left_finger")]))[: col.shape[0]]
    torch.testing.assert_close(col, flat.reshape(-1, 64, 3))
