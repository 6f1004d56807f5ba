"""Pure resampling functions: streams sampled at raw times -> one frame every 1/fps seconds.

Semantics (documented in TACTILE_EXTENSION.md):

* The output grid is t_k = t_start + k / fps for every t_k not after t_end, where
  [t_start, t_end] is the span that every stream covers. Without timestamps a stream's sample i
  is at i / raw_fps, so 30 Hz -> 6 fps keeps raw frames 0, 5, 10, ...
* Images, state, tactile point clouds and contact take the sample nearest to t_k. When it is
  further than the tolerance from t_k the frame is still written (the nearest sample is held)
  and the gap is counted and reported.
* Frame k owns the window [t_k, t_k + 1/fps). Slip is "any slip within the window", so a slip
  event shorter than the output period survives downsampling.
* Action modes: "last" (default) takes the last command in the window, the target the arm is
  driven toward when the next kept observation is taken; "first" takes the command at t_k;
  "mean" averages the window. An empty window (a gap) falls back to the nearest command.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ACTION_MODES = ("last", "first", "mean")
# Float guard for window edges: raw sample times i/30 and grid times k/6 coincide only up to
# rounding, and a sample exactly on an edge belongs to the window that starts there.
_EDGE_EPS = 1e-6


@dataclass(frozen=True)
class Grid:
    times: np.ndarray  # (K,) seconds
    fps: float

    @property
    def window_ends(self) -> np.ndarray:
        return self.times + 1.0 / self.fps


def make_grid(spans: list[tuple[float, float]], fps: float) -> Grid:
    """Output times over the span all streams cover. `spans`: (first, last) time per stream."""
    t_start = max(s for s, _ in spans)
    t_end = min(e for _, e in spans)
    if t_end < t_start:
        return Grid(np.zeros(0), fps)
    k = int(np.floor((t_end - t_start) * fps + _EDGE_EPS)) + 1
    return Grid(t_start + np.arange(k) / fps, fps)


def nearest(times: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Index of the sample nearest to each grid time, and its distance in seconds."""
    idx = np.searchsorted(times, grid.times)
    idx = np.clip(idx, 1, len(times) - 1) if len(times) > 1 else np.zeros_like(idx)
    if len(times) > 1:
        left = times[idx - 1]
        right = times[idx]
        idx = np.where(np.abs(grid.times - left) <= np.abs(right - grid.times), idx - 1, idx)
    gap = np.abs(times[idx] - grid.times)
    return idx, gap


def windows(times: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """[lo, hi) sample indices inside each frame's window [t_k, t_k + 1/fps)."""
    lo = np.searchsorted(times, grid.times - _EDGE_EPS, side="left")
    hi = np.searchsorted(times, grid.window_ends - _EDGE_EPS, side="left")
    return lo, hi


def window_any(flags: np.ndarray, times: np.ndarray, grid: Grid) -> np.ndarray:
    """(K,) bool: any flag set within each frame's window (nearest sample if the window is empty)."""
    lo, hi = windows(times, grid)
    csum = np.concatenate([[0], np.cumsum(flags.astype(np.int64))])
    hits = (csum[hi] - csum[lo]) > 0
    empty = hi <= lo
    if empty.any():
        idx, _ = nearest(times, grid)
        hits = np.where(empty, flags[idx].astype(bool), hits)
    return hits


def downsample_actions(action: np.ndarray, times: np.ndarray, grid: Grid, mode: str) -> np.ndarray:
    """(K, A) actions at the output rate, per the documented `mode`."""
    if mode not in ACTION_MODES:
        raise ValueError(f"action mode must be one of {ACTION_MODES}, got '{mode}'")
    near, _ = nearest(times, grid)
    if mode == "first":
        return action[near]
    lo, hi = windows(times, grid)
    empty = hi <= lo
    if mode == "last":
        idx = np.where(empty, near, hi - 1)
        return action[idx]
    csum = np.concatenate([np.zeros((1, action.shape[1])), np.cumsum(action.astype(np.float64), axis=0)])
    count = np.maximum(hi - lo, 1)[:, None]
    mean = (csum[hi] - csum[lo]) / count
    return np.where(empty[:, None], action[near], mean).astype(action.dtype)
