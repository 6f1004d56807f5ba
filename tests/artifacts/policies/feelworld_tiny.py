"""Golden artifacts of the `tiny` FeelWorld policy, in LeRobot's manner (its
`tests/artifacts/policies/`): for a fixed seed, the loss terms (train mode, context noise from
the seeded global generator), gradient statistics per parameter after one backward pass, and a
fixed-seed CEM plan. `tests/integration/test_golden.py` compares a fresh run with
`feelworld_tiny.json`. Regenerate only when a change is meant to alter them, and say why:

    PYTHONPATH=tests python tests/artifacts/policies/feelworld_tiny.py --why "what changed and why"

(from the repository root with the project installed: it builds the policy with `tests/helpers.py`,
as the test does).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
ARTIFACT = HERE / "feelworld_tiny.json"


def compute() -> dict:
    import torch

    from lerobot_feelworld import features as F

    from helpers import plan_latents, tiny_policy, training_batch  # tests/ on the path (see above)

    # Statistics with mean != 0 and std != 1, so that a value left in the wrong units shows.
    q_mean = torch.tensor([0.5, -1.0, 1.5, 0.2, -0.3, 0.1, 40.0])
    q_std = torch.tensor([0.4, 0.6, 0.5, 0.3, 0.7, 0.9, 15.0])
    a_mean, a_std = q_mean + 0.1, q_std * 1.3
    stats = {
        F.STATE_KEY: {"mean": q_mean, "std": q_std, "min": q_mean - 3 * q_std, "max": q_mean + 3 * q_std},
        F.ACTION_KEY: {"mean": a_mean, "std": a_std, "min": a_mean - 2.5 * a_std, "max": a_mean + 2 * a_std},
    }
    pol = tiny_policy(0, stats=stats)
    batch = training_batch(pol.config, batch=2, seed=0)
    pol.train()
    torch.manual_seed(1234)  # the context noise of Eq. 13
    loss, terms = pol.forward(batch)
    loss.backward()
    grads = {
        name: [round(float(p.grad.norm()), 6), round(float(p.grad.abs().max()), 6)]
        for name, p in pol.named_parameters()
        if p.grad is not None
    }
    pol.eval()
    pol.zero_grad(set_to_none=True)
    with torch.no_grad():
        result = plan_latents(pol, seed=0, batch=2, plan_seed=1)
    return {
        "loss": round(float(loss.detach()), 6),
        "loss_terms": {k: round(float(v), 6) for k, v in sorted(terms.items())},
        "grad_norm_and_absmax": grads,
        "plan_best": [[[round(float(x), 5) for x in step] for step in row] for row in result.best],
        "plan_best_cost": [round(float(x), 5) for x in result.best_cost],
        "plan_mean": [[[round(float(x), 5) for x in step] for step in row] for row in result.mean],
    }


def main() -> None:
    import torch

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--why", required=True, help="why the golden values change (kept in the file)")
    args = ap.parse_args()
    out = {"why": args.why, "torch": torch.__version__, **compute()}
    ARTIFACT.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {ARTIFACT}")


if __name__ == "__main__":
    main()
