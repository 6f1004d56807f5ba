"""feelworld-viz: the rerun recording holds cameras, tactile clouds, contact / slip and state;
the contact sheet is written; displacement colours follow the clouds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dataset_tools import viz
from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.synth import SynthConfig, generate


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("viz")
    generate(
        d / "raw",
        1,
        SynthConfig(frames=30, height=24, width=32, points=16, cameras=("cam_high",), slip_prob=1.0),
    )
    convert(
        ConvertConfig(
            raw_dir=d / "raw",
            repo_id="t/v",
            root=d / "ds",
            vcodec="h264",
            progress=False,
            tactile_storage="flat",
        )
    )
    return d / "ds"


def test_displacement_and_colours():
    clouds = np.zeros((3, 2, 3), np.float32)
    clouds[1, 0, 2] = -0.75  # half the colour scale
    clouds[2, 1] = (3.0, 4.0, 0.0)  # 5 mm: saturated
    d = viz.displacement(clouds)
    np.testing.assert_allclose(d, [[0, 0], [0.75, 0], [0, 5.0]])
    c = viz.displacement_colours(d)
    assert tuple(c[0, 0]) == (40, 90, 230) and tuple(c[2, 1]) == (230, 40, 30)
    assert tuple(c[1, 0]) == (135, 65, 130)


def test_save_writes_a_recording_with_tactile_labels_and_state(dataset, tmp_path):
    from rerun.experimental import RrdReader

    rrd = tmp_path / "ep.rrd"
    viz.main(["--repo-id", "t/v", "--root", str(dataset), "--save", str(rrd)])
    schema = RrdReader(str(rrd)).store().schema()
    paths = set(schema.entity_paths())
    want = {
        "/cameras/cam_high",
        "/tactile/left_finger",
        "/tactile/right_finger",
        "/labels/contact",
        "/labels/slip",
        "/state/gripper",
        "/state/joint_1",
    }
    assert want <= paths, sorted(paths)
    points = {str(c) for c in schema.component_columns() if "tactile/left_finger" in str(c)}
    assert any("Points3D:positions" in c for c in points) and any("Points3D:colors" in c for c in points)


def test_episode_arrays_and_contact_sheet(dataset, tmp_path):
    ep = viz.load_episode("t/v", dataset, 0)
    assert ep["tactile"]["left_finger"].shape == (6, 16, 3)  # flat storage read back as (N, 3)
    assert set(ep["labels"]) == {"contact", "slip"} and ep["labels"]["contact"].max() == 1.0
    png = tmp_path / "sheet.png"
    viz.main(["--repo-id", "t/v", "--root", str(dataset), "--png", str(png), "--png-frames", "3"])
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[0] > 400 and img.shape[1] > 400


def test_not_a_dataset_is_one_line(tmp_path):
    with pytest.raises(SystemExit, match="is not a LeRobot dataset"):
        viz.main(["--repo-id", "t/v", "--root", str(tmp_path), "--png", str(tmp_path / "x.png")])
