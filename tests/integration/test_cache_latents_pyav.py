"""feelworld-cache-latents where torchcodec cannot load (PyAV decodes): a frame whose presentation
time sits off the table's grid, by less than half a frame period, is still the right frame.

LeRobot's PyAV path (`decode_video_frames_pyav`) wants every frame within 1e-4 s of
`from_timestamp + timestamp` and raises `FrameTimestampError` otherwise; the cache decodes each
episode once with the converter's rule (half a frame period, `video_check`) instead.
"""

from __future__ import annotations

import shutil

import av
import numpy as np
import pytest
import torch

from helpers import CAMERAS
from tiny_dataset import write_tiny_dataset

REPO = "local/tiny_feelworld"
SHIFT_S = 5e-4  # off the grid by 0.5 ms: five times LeRobot's tolerance, 1/333 of a 6 fps period


@pytest.fixture
def no_torchcodec(monkeypatch):
    """The machine without FFmpeg's shared libraries: the backend choice says PyAV."""
    import dataset_tools.cache_latents as cl

    monkeypatch.setattr(cl, "video_backend", lambda: "pyav")


def shift_frame(path, at_s: float, by_s: float) -> None:
    """Remux `path` (no re-encoding) with the packet presented at `at_s` moved by `by_s`."""
    tmp = path.with_name("shifted.mp4")
    with av.open(str(path)) as src, av.open(str(tmp), "w") as dst:
        ins = src.streams.video[0]
        out = dst.add_stream_from_template(template=ins, opaque=True)
        out.time_base = ins.time_base
        at, by = round(at_s / ins.time_base), round(by_s / ins.time_base)
        for pkt in src.demux(ins):
            if pkt.dts is None:
                continue
            if pkt.pts == at:
                pkt.pts, pkt.dts = pkt.pts + by, pkt.dts + by
            pkt.stream = out
            dst.mux(pkt)
    shutil.move(tmp, path)


@pytest.mark.e2e
def test_cache_latents_with_pyav_takes_an_off_grid_last_frame(no_torchcodec, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.video_utils import FrameTimestampError

    from dataset_tools.cache_latents import build_policy, cache_latents
    from lerobot_feelworld.features import VISUAL_LATENT_KEY, is_tactile_key

    root = write_tiny_dataset(tmp_path / "ds", episodes=2, frames=14)
    src = LeRobotDataset(REPO, root=root, video_backend="pyav")
    ep0 = src.meta.episodes[0]
    last = int(ep0["dataset_to_index"]) - 1  # the last frame of episode 0, mid-file
    key = f"observation.images.{CAMERAS[0]}"
    assert ep0[f"videos/{key}/to_timestamp"] < src.meta.episodes[1][f"videos/{key}/to_timestamp"]
    shift_frame(
        root / src.meta.get_video_file_path(0, key), ep0[f"videos/{key}/from_timestamp"] + last / 6, SHIFT_S
    )

    src = LeRobotDataset(REPO, root=root, video_backend="pyav")
    with pytest.raises(FrameTimestampError):  # what the cache ran into before
        src[last]

    policy = build_policy(src.meta.features, preset="tiny", cameras=list(CAMERAS))
    res = cache_latents(REPO, root, tmp_path / "cache", policy, batch_size=5, progress=False)
    assert (res["episodes"], res["frames_now"]) == (2, 28)

    cache = LeRobotDataset(f"{REPO}_latents", root=tmp_path / "cache", video_backend="pyav")
    tactile = [k for k in src.meta.features if is_tactile_key(k)]
    loose = LeRobotDataset(REPO, root=root, video_backend="pyav", tolerance_s=1e-3)
    for i in (0, last - 1, last, last + 1, 27):  # the same latents as the encoders give LeRobot's items
        item = loose[i]
        with torch.no_grad():
            want = policy.world.encode_latents({k: item[k][None] for k in policy.camera_keys + tactile})
        torch.testing.assert_close(
            cache[i][VISUAL_LATENT_KEY], want[VISUAL_LATENT_KEY][0], rtol=1e-4, atol=1e-5
        )
    np.testing.assert_array_equal(
        np.stack([np.asarray(x) for x in cache.hf_dataset["observation.state"]]),
        np.stack([np.asarray(x) for x in src.hf_dataset["observation.state"]]),
    )
