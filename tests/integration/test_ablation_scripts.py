"""The ablation examples (`examples/compare_ablations_{cpu,gpu}.sh`, sharing `ablations.sh`) with
every tool they call replaced by a stub that logs its arguments: the four Table I ablations are
trained with the right switches and compared in one feelworld-eval call."""

import os
import subprocess
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
TOOLS = ["feelworld-synth", "feelworld-convert", "feelworld-pretrain-tactile", "feelworld-train-decoder",
         "feelworld-eval", "lerobot-train", "accelerate"]  # fmt: skip
ABLATIONS = ["full", "no_gate", "no_hierarchical", "visual_only"]


def _calls(script: str, tmp_path: Path) -> list[list[str]]:
    stubs = tmp_path / "bin"
    stubs.mkdir()
    for tool in TOOLS:
        (stubs / tool).write_text(f'#!/bin/sh\necho "{tool} $*" >> "$STUB_LOG"\n')
        (stubs / tool).chmod(0o755)
    log = tmp_path / "calls.log"
    env = {**os.environ, "PATH": f"{stubs}{os.pathsep}{os.environ['PATH']}", "STUB_LOG": str(log),
           "DATA": str(tmp_path / "data"), "REPO": "me/data"}  # fmt: skip
    subprocess.run(["bash", str(EXAMPLES / script), str(tmp_path / "out")], env=env, check=True,
                   capture_output=True)  # fmt: skip
    return [line.split() for line in log.read_text().splitlines()]


@pytest.mark.parametrize(
    "script, device", [("compare_ablations_cpu.sh", "cpu"), ("compare_ablations_gpu.sh", "cuda")]
)
def test_four_ablations_trained_and_compared(script, device, tmp_path):
    calls = _calls(script, tmp_path)
    out = tmp_path / "out"
    trains = [c for c in calls if "--policy.type=feelworld" in c]
    assert [next(a for a in c if a.startswith("--policy.ablation=")) for c in trains] == [
        f"--policy.ablation={a}" for a in ABLATIONS
    ]
    tac = f"--policy.tactile_encoder={out}/tactile/tactile_encoder.safetensors"
    assert [tac in c for c in trains] == [True, True, True, False]
    assert ["--policy.planner_cost=visual_only" in c for c in trains] == [False, False, True, True]
    assert all(f"--policy.device={device}" in c and f"--output_dir={out}/train_{a}" in c
               for a, c in zip(ABLATIONS, trains, strict=True))  # fmt: skip
    (ev,) = [c for c in calls if c[0] == "feelworld-eval"]
    ckpts = ev[ev.index("--policy-path") + 1 : ev.index("--policy-path") + 5]
    assert ckpts == [f"{out}/train_{a}/checkpoints/last/pretrained_model" for a in ABLATIONS]
    assert ev[ev.index("--names") + 1 : ev.index("--names") + 5] == ABLATIONS
    assert ev[ev.index("--decoder") + 1] == f"{out}/decoder/visual_decoder.safetensors"
    assert ev[ev.index("--tactile-decoder") + 1] == f"{out}/tactile/tactile_decoder.safetensors"
    assert ev[ev.index("--out") + 1] == f"{out}/eval" and ("--device" in ev) == (device == "cuda")
    data = f"{out}/dataset" if device == "cpu" else str(tmp_path / "data")
    assert ev[ev.index("--dataset-root") + 1] == data
