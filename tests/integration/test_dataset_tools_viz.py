"""feelworld-viz: the rerun recording holds cameras, tactile clouds, contact / slip and state;
the contact sheet is written with its colour bar, separate joint / gripper axes and the
outcome in its title; displacement is from the undeformed pad; bad episode indices are one line."""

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
        )
    )
    return d / "ds"


def test_displacement_is_from_the_undeformed_pad_and_colours():
    clouds = np.zeros((3, 2, 3), np.float32)
    clouds[:, 1] = (2.0, -1.0, -0.6)  # pressed from the first frame on: never "0 mm"
    clouds[1, 0, 2] = -0.75  # half the colour scale
    clouds[2, 0] = (3.0, 4.0, 0.0)  # moved in the plane only: no displacement from the pad surface
    d = viz.displacement(clouds)
    np.testing.assert_allclose(d, [[0, 0.6], [0.75, 0.6], [0, 0.6]])
    c = viz.displacement_colours(np.array([0.0, 0.75, 5.0]))
    assert tuple(c[0]) == (40, 90, 230) and tuple(c[2]) == (230, 40, 30)  # 5 mm: saturated
    assert tuple(c[1]) == (135, 65, 130)
    # The colour bar's colormap is the same ramp.
    cmap = viz.displacement_colormap()
    np.testing.assert_allclose(np.array(cmap(0.5)[:3]) * 255, [135, 65, 130], atol=1.0)


def test_title_says_the_outcome():
    ep = {"task": "grasp", "episode": 3, "outcome": "failure", "perturbation": "slip"}
    assert viz.sheet_title(ep) == "grasp\nepisode 3: outcome failure, perturbation slip"
    assert viz.sheet_title({"task": "grasp", "episode": 0, "outcome": None}) == (
        "grasp\nepisode 0: outcome not recorded"
    )


@pytest.mark.e2e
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


@pytest.mark.e2e
def test_episode_arrays_and_contact_sheet(dataset, tmp_path):
    ep = viz.load_episode("t/v", dataset, 0)
    assert ep["tactile"]["left_finger"].shape == (6, 16, 3)  # the default (flat) storage read back as (N, 3)
    assert set(ep["labels"]) == {"contact", "slip"} and ep["labels"]["contact"].max() == 1.0
    png = tmp_path / "sheet.png"
    viz.main(["--repo-id", "t/v", "--root", str(dataset), "--png", str(png), "--png-frames", "3"])
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[0] > 400 and img.shape[1] > 400


@pytest.mark.e2e
def test_sheet_axes_colour_bar_and_progress(dataset, tmp_path, monkeypatch, capsys):
    import matplotlib.pyplot as plt

    figs = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    ep = viz.load_episode("t/v", dataset, 0)
    viz.main(["--repo-id", "t/v", "--root", str(dataset), "--png", str(tmp_path / "s.png")])
    assert "read episode 0" in capsys.readouterr().err  # the progress bar
    (fig,) = figs
    by_label = {a.get_ylabel(): a for a in fig.axes}
    # The colour bar, with its unit, spans the clouds' 0 .. DISPLACEMENT_SCALE_MM.
    bar = by_label[viz.DISPLACEMENT_LABEL]
    assert "(mm)" in viz.DISPLACEMENT_LABEL and bar.get_ylim() == (0.0, viz.DISPLACEMENT_SCALE_MM)
    # Joints in rad and the gripper in mm on separate axes.
    joints = [
        ln.get_label() for ln in by_label["joints (rad)"].get_lines() if not ln.get_label().startswith("_")
    ]
    assert joints == [f"joint_{i}" for i in range(1, 7)]
    (grip,) = [ln for ln in by_label["gripper (mm)"].get_lines() if ln.get_label() == "gripper"]
    np.testing.assert_allclose(grip.get_ydata(), ep["state"][:, 6])
    assert fig.texts[0].get_text().endswith("outcome not recorded")  # the synthetic files say none
    viz.main(["--repo-id", "t/v", "--root", str(dataset), "--png", str(tmp_path / "q.png"), "--no-progress"])
    assert "read episode" not in capsys.readouterr().err


@pytest.mark.parametrize("episode", [1, -1])
def test_out_of_range_episode_names_the_valid_range(dataset, tmp_path, episode):
    with pytest.raises(SystemExit) as e:
        viz.main(
            [
                "--repo-id",
                "t/v",
                "--root",
                str(dataset),
                "--episode",
                str(episode),
                "--png",
                str(tmp_path / "x.png"),
            ]
        )
    msg = str(e.value)
    assert f"--episode {episode}: expected an episode index in 0..0 (the dataset has 1 episode)" in msg
    assert "\n" not in msg and msg.startswith("error: ")


def test_not_a_dataset_is_one_line(tmp_path):
    with pytest.raises(SystemExit, match="is not a LeRobot dataset"):
        viz.main(["--repo-id", "t/v", "--root", str(tmp_path), "--png", str(tmp_path / "x.png")])
