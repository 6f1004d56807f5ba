"""The converter's settings reach the episode spec in its units: the tolerance given in ms is
seconds in the spec, and a 20 ms gap is reported under the default 25 ms only when it is larger."""

from __future__ import annotations

import numpy as np

from dataset_tools import resample
from dataset_tools.convert import ConvertConfig
from dataset_tools.episode import _Picker


def test_spec_takes_the_tolerance_in_seconds_and_the_output_rate(tmp_path):
    spec = ConvertConfig(
        raw_dir=tmp_path, repo_id="u/x", root=tmp_path / "out", time_tolerance_ms=25.0
    ).spec()
    assert spec.time_tolerance_s == 0.025 and spec.fps == 6.0


def test_a_gap_over_the_default_tolerance_is_counted(tmp_path):
    spec = ConvertConfig(raw_dir=tmp_path, repo_id="u/x", root=tmp_path / "out").spec()
    grid = resample.Grid(np.array([0.0, 1 / 6, 2 / 6]), 6.0)
    times = np.array([0.0, 1 / 6 + 0.04, 2 / 6])  # the middle sample is 40 ms late
    pick = _Picker(grid, spec.time_tolerance_s)
    np.testing.assert_array_equal(pick("state", times), [0, 1, 2])
    assert pick.gaps["state"][0] == 1 and abs(pick.gaps["state"][1] - 0.04) < 1e-9


def test_the_grid_covers_only_the_span_every_stream_covers():
    # State from 0 s to 1 s; a tactile stream that starts 0.1 s late and stops 0.2 s early.
    grid = resample.make_grid([(0.0, 1.0), (0.1, 0.8)], 6.0)
    np.testing.assert_allclose(grid.times, 0.1 + np.arange(5) / 6.0)
    assert grid.times[0] >= 0.1 and grid.times[-1] <= 0.8
