"""Shared pieces of the benchmark scripts: synthetic inputs, timers, matmul peak."""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from collections.abc import Callable

import torch

from lerobot_feelworld import features as F

CAMERAS = ("cam_high", "cam_left_wrist")
SENSORS = ("left_finger", "right_finger")


def policy_features(image_hw=(240, 320), n_points=256):
    return F.policy_features({c: image_hw for c in CAMERAS}, {s: n_points for s in SENSORS})


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], object], device: torch.device, repeat: int = 3) -> float:
    """Median wall time of `fn` in seconds over `repeat` runs (after the caller's warm-up)."""
    times = []
    for _ in range(repeat):
        sync(device)
        t = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t)
    return sorted(times)[len(times) // 2]


def count_flops(fn: Callable[[], object]) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def matmul_peak(device: torch.device, dtype: torch.dtype, n: int = 2048, repeat: int = 5) -> float:
    """Measured dense matmul throughput in FLOP/s on this device and dtype."""
    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    a @ b
    sec = timed(lambda: a @ b, device, repeat)
    return 2 * n**3 / sec


def describe_device(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"CPU, {torch.get_num_threads()} threads"


# glibc's mallopt parameters (malloc.h).
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
HOLD_MMAP_THRESHOLD, HOLD_TRIM_THRESHOLD = 32 << 20, 1 << 30


def hold_freed_memory() -> bool:
    """Keep freed heap memory in this process (glibc only; False elsewhere).

    glibc's malloc hands large freed blocks back to the OS (blocks above the mmap threshold,
    and the top of the heap past the trim threshold), and the next allocation of that size
    page-faults its memory in again. The imagined rollouts allocate and free megabytes per step,
    so on CPU those faults cost time on every step. This sets the mmap threshold to glibc's
    maximum (32 MiB) and the trim threshold to 1 GiB, process-wide: the same as starting the
    process with MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=1073741824.
    """
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, HOLD_MMAP_THRESHOLD)) and bool(
        mallopt(M_TRIM_THRESHOLD, HOLD_TRIM_THRESHOLD)
    )


def random_policy(cfg):
    """A random-initialised (seed 0) policy of `cfg` in eval mode, with its processors, on unit
    state and action statistics (speed does not depend on the weights or the statistics)."""
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
    from lerobot_feelworld.processor_feelworld import make_feelworld_pre_post_processors

    unit = {"mean": torch.zeros(7), "std": torch.ones(7), "min": -torch.ones(7), "max": torch.ones(7)}
    stats = {F.STATE_KEY: unit, F.ACTION_KEY: dict(unit)}
    torch.manual_seed(0)
    policy = FeelWorldPolicy(cfg, dataset_stats=stats).eval()
    pre, post = make_feelworld_pre_post_processors(cfg, dataset_stats=stats)
    return policy, pre, post
