"""Kernel choices of imagined rollouts, decided once and passed as an argument.

A `Kernels` value says how the dynamics computes (never what): the attention fast paths
(`fast_paths`; off = the plain reference path, the same function, tested), the precision of the
imagined rollouts (`precision`), torch.compile of the per-frame block steps (`compile`) and how
many candidates are imagined at once (`chunk`). It is built once (by `WorldModel` from the
config) and handed down to every call: no module is switched per call, nothing is global. The
compiled step functions belong to the `Kernels` value that asked for them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field, fields

import torch

PRECISIONS = ("float32", "bfloat16")

# On CPU the imagined rollouts are memory-bound: `chunk=0` imagines the candidates in chunks whose
# per-token activations (tokens x width floats) stay within this many elements (1 MiB of float32,
# half the benchmark CPU's per-core L2), so that the elementwise work between the matmuls
# (LayerNorm, GELU, residuals, the cache) runs from cache, not from memory.
CPU_CHUNK_ELEMENTS = 1 << 18


@dataclass(frozen=True)
class Kernels:
    """How imagined rollouts are computed (speed only; `benchmarks/bench_plan.py` measures it).

    The fields are the config's `planner_<name>` fields (`from_config`)."""

    fast_paths: bool = True
    precision: str = "float32"  # or "bfloat16": imagined rollouts under bf16 autocast
    compile: bool = False  # torch.compile of the per-frame steps of imagined frames
    chunk: int = 0  # candidates imagined at once per context row; 0 = `chunk_for`'s choice
    _compiled: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.chunk < 0:
            raise ValueError(f"chunk must be >= 0 candidates (0 = auto), got {self.chunk}")

    @classmethod
    def from_config(cls, config) -> Kernels:
        """From a config's `planner_fast_paths`, `planner_precision`, `planner_compile`,
        `planner_chunk` (one name per knob: the config's)."""
        return cls(**{f.name: getattr(config, "planner_" + f.name) for f in fields(cls) if f.init})

    def step(self, fn: Callable) -> Callable:
        """`fn` itself, or with `compile` its torch.compile, built once per `Kernels` value."""
        if not self.compile:
            return fn
        if fn not in self._compiled:
            self._compiled[fn] = torch.compile(fn, dynamic=False)
        return self._compiled[fn]

    @contextmanager
    def autocast(self, device_type: str) -> Iterator[None]:
        """The precision of imagined rollouts (costs and the CEM stay in float32)."""
        ctx = torch.autocast(device_type, dtype=torch.bfloat16) if self.precision == "bfloat16" else nullcontext()
        with ctx:
            yield

    def chunk_for(self, samples: int, per_candidate: int, device_type: str) -> int:
        """Candidates per chunk: `chunk` when set; else all of them on GPU, and on CPU as many as
        keep one activation (candidates x `per_candidate` elements) within `CPU_CHUNK_ELEMENTS`."""
        if self.chunk:
            return self.chunk
        if device_type != "cpu":
            return samples
        return max(1, min(samples, CPU_CHUNK_ELEMENTS // per_candidate))


DEFAULT_KERNELS = Kernels()
REFERENCE_KERNELS = Kernels(fast_paths=False)
