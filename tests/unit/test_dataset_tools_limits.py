"""The recorder reader refuses joint angles / gripper openings outside the Imeta-Y1's limits
(`imeta_hdf5.check_limits`): a state written in other units (x1e6 fixed point, degrees) would
otherwise convert silently."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from dataset_tools import convert as convert_cli
from dataset_tools.errors import RawDataError
from dataset_tools.imeta_hdf5 import LIMIT_MARGIN, ImetaHdf5Reader, check_limits
from lerobot_feelworld import features as F

from raw_files import frame_of, write_official, write_recorder


def _set(path, name, fn):
    with h5py.File(path, "a") as f:
        arr = f[name][()]
        f[name][...] = fn(arr)


@pytest.fixture
def official(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_official(p, T=40)
    return p


def test_fixtures_are_within_limits_and_keep_their_frame_numbers(official, tmp_path):
    raw = ImetaHdf5Reader().read(official)
    assert frame_of(raw.state).tolist() == list(range(40))
    write_recorder(tmp_path / "episode_1.hdf5", T=60, dim=14)
    assert ImetaHdf5Reader().read(tmp_path / "episode_1.hdf5").state.shape == (60, 14)


def test_state_in_micro_units_is_refused_with_frame_value_and_hint(official):
    _set(official, "observation/state", lambda a: a * 1e6)
    with pytest.raises(RawDataError) as e:
        ImetaHdf5Reader().read(official)
    msg = str(e.value)
    # frame 0 column 1 (joint_2 at 0.01 rad) is the first value outside: 0.01 * 1e6
    assert "episode_0.hdf5: field '/observation/state'" in msg
    assert "joint_2.pos within [-3.5, 0.2] rad" in msg and "at frame 0, column 1" in msg
    assert "10000.0" in msg and "scaled by 1e6" in msg and "--no-limit-check" in msg


def test_degrees_are_named(official):
    _set(official, "observation/state", lambda a: np.where(np.arange(7) == 0, 90.0, a).astype(np.float32))
    with pytest.raises(RawDataError, match=r"joint_1.pos .*90.0 at frame 0, column 0.*degrees"):
        ImetaHdf5Reader().read(official)


def test_the_margin_is_the_boundary(official):
    high = F.IMETA_Y1_ACTION_HIGH[1] + LIMIT_MARGIN[1]

    def joint2(v, frame):
        def fn(a):
            a = a.copy()
            a[frame, 1] = v
            return a

        return fn

    _set(official, "observation/state", joint2(high - 1e-3, 5))
    ImetaHdf5Reader().read(official)  # just inside
    _set(official, "observation/state", joint2(high + 1e-2, 17))
    with pytest.raises(RawDataError, match=r"at frame 17, column 1 \(1 values outside\)"):
        ImetaHdf5Reader().read(official)


def test_gripper_stroke_and_action_are_checked(official):
    _set(official, "action", lambda a: np.where(np.arange(7) == 6, 90.0, a).astype(np.float32))
    with pytest.raises(RawDataError) as e:
        ImetaHdf5Reader().read(official)
    assert "field '/action'" in str(e.value) and "gripper.pos within [0, 80] mm" in str(e.value)
    assert "looks" not in str(e.value)  # 10 mm past the stroke: other limits, not other units
    _set(official, "action", lambda a: np.where(np.arange(7) == 6, 84.0, a).astype(np.float32))
    ImetaHdf5Reader().read(official)  # 4 mm past the stroke: within the margin


def test_two_arms_are_checked_per_arm(tmp_path):
    p = tmp_path / "episode_0.hdf5"
    write_recorder(p, T=20, dim=14)
    _set(p, "observation/state", lambda a: np.where(np.arange(14) == 8, -4.0, a).astype(np.float32))
    with pytest.raises(RawDataError, match=r"left_joint_2.pos within \[-3.5, 0.2\].*column 8"):
        ImetaHdf5Reader().read(p)


def test_opt_out(official):
    _set(official, "observation/state", lambda a: a * 1e6)
    raw = ImetaHdf5Reader(limit_check=False).read(official)
    assert raw.state[0, 1] == pytest.approx(1e4)


def test_pure_check_by_hand():
    ok = np.zeros((3, 7), np.float32)
    check_limits(ok, "f", "s")
    bad = ok.copy()
    bad[2, 2] = -0.5  # joint_3's low limit is -0.2, margin 0.2
    with pytest.raises(
        RawDataError, match=r"joint_3.pos within \[-0.2, 4.1\] rad .* \+- 0.2.*-0.5 at frame 2, column 2"
    ):
        check_limits(bad, "f", "s")


def test_cli_says_it_in_one_line(official, tmp_path):
    _set(official, "observation/state", lambda a: a * 1e6)
    argv = [
        "--raw-dir",
        str(official.parent),
        "--repo-id",
        "t/x",
        "--root",
        str(tmp_path / "out"),
        "--no-progress",
    ]
    with pytest.raises(SystemExit) as e:
        convert_cli.main(argv)
    msg = str(e.value)
    assert msg.startswith("error: ") and "episode_0.hdf5" in msg and "frame 0" in msg and "1e6" in msg
    assert convert_cli.parse_args([*argv, "--no-limit-check"]).no_limit_check
    assert convert_cli._config(convert_cli.parse_args([*argv, "--no-limit-check"])).limit_check is False
