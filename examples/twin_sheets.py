"""Picture sheets of the twin's hidden properties at work, with the pads' readings.

    python examples/twin_sheets.py --out sheets/     # chip_breaks.png, fruit_slip_caught.png, usb_jam.png

Each sheet follows one scripted episode: a chip squeezed above its breaking force (the quarters
fall apart), a fruit whose grasp slips and is caught (`slip_recover`), a plug pressed on the
socket's rim until it jams. Rows are moments of the episode; columns are the two cameras and
both pads' indentation (mm, pad frame) with shear arrows; the bottom panel is the timeline of
grip force, contact and slip. Rendering needs MUJOCO_GL (egl or osmesa), as the twin does.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

SHEETS = {
    # name: (task, perturbation, seed, control steps, hidden overrides)
    "chip_breaks": ("chip", "strong", 12, 40, {}),
    "fruit_slip_caught": ("fruit", "slip_recover", 3, 70, {}),
    "usb_jam": ("usb", "misaligned", 5, 55, {"jam_force_n": 3.0}),
}


def record(task, perturbation, seed, steps, hidden, size=(240, 320), taxels=(16, 16)):
    from lerobot_feelworld.sim.core import TwinSim
    from lerobot_feelworld.sim.expert import Expert
    from lerobot_feelworld.sim.model import RenderSize

    sim = TwinSim(task, image_size=RenderSize(*size), taxels=taxels)
    sim.reset(seed, hidden=hidden or None)
    expert = Expert(sim, perturbation, np.random.default_rng(seed))
    ticks = []

    def on_tick(s, cmd):
        r = s.tactile()
        ticks.append(
            {
                "tick": s.time_ticks,
                "force": s.task.grip_force(s.model, s.data),
                "contact": s.contact(),
                "slip": s.slip(),
                "outcome": s.outcome(),
                "pads": {k: (v.points.copy(), v.normal_force, v.slip_speed) for k, v in r.items()},
                "frames": {c: s.render(c) for c in ("cam_high", "cam_right_wrist")},
            }
        )

    try:
        for _ in range(steps):
            sim.step(expert.act(), on_tick)
        grids = {k: p.grid for k, p in sim.pads.items()}
    finally:
        sim.close()
    return ticks, grids, taxels


def moments(ticks) -> list[int]:
    """Ticks worth a row: first contact, the event (break, slip, jam), its aftermath, the end."""
    idx = [i for i, t in enumerate(ticks) if t["contact"]]
    first = idx[0] if idx else 0
    slips = [i for i, t in enumerate(ticks) if t["slip"]]
    failed = [i for i, t in enumerate(ticks) if t["outcome"] in ("broken", "jammed", "bruised")]
    event = failed[0] if failed else (slips[0] if slips else len(ticks) // 2)
    after = min(event + 8, len(ticks) - 1)
    out = sorted({first, max(event - 1, 0), event, after, len(ticks) - 1})
    return out[:5]


def draw(name, ticks, grids, taxels, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = moments(ticks)
    fig = plt.figure(figsize=(13, 2.7 * len(rows) + 2.6))
    gs = fig.add_gridspec(len(rows) + 1, 4, height_ratios=[1] * len(rows) + [0.9])
    nx, ny = taxels
    vmax = max(
        max(float((grids[k][:, 2] - p[0][:, 2]).max()) for k, p in ticks[i]["pads"].items()) for i in rows
    )
    vmax = max(vmax, 0.05)
    im = None
    for r, i in enumerate(rows):
        t = ticks[i]
        for c, cam in enumerate(("cam_high", "cam_right_wrist")):
            ax = fig.add_subplot(gs[r, c])
            ax.imshow(t["frames"][cam])
            ax.set_axis_off()
            if c == 0:
                ax.set_title(
                    f"tick {t['tick']} ({t['tick'] / 30:.2f} s): {t['outcome']}, grip {t['force']:.2f} N, "
                    f"contact {int(t['contact'])}, slip {int(t['slip'])}",
                    fontsize=8,
                    loc="left",
                )
        for c, (sensor, (points, fn, speed)) in enumerate(t["pads"].items()):
            ax = fig.add_subplot(gs[r, 2 + c])
            grid = grids[sensor]
            depth = (grid[:, 2] - points[:, 2]).reshape(nx, ny)
            extent = (grid[:, 1].min(), grid[:, 1].max(), grid[:, 0].max(), grid[:, 0].min())
            im = ax.imshow(depth, cmap="magma", vmin=0, vmax=vmax, extent=extent, aspect="equal")
            shear = (points[:, :2] - grid[:, :2]).reshape(nx, ny, 2)
            k = max(nx // 8, 1)
            ax.quiver(
                grid[:, 1].reshape(nx, ny)[::k, ::k],
                grid[:, 0].reshape(nx, ny)[::k, ::k],
                shear[::k, ::k, 1],
                shear[::k, ::k, 0],
                color="cyan",
                angles="xy",
                scale_units="xy",
                scale=0.2,
                width=0.006,
            )
            ax.set_title(f"{sensor}: {fn:.2f} N, patch speed {speed:.1f} mm/s", fontsize=8)
            ax.set_xlabel("pad y (mm)", fontsize=7)
            ax.set_ylabel("pad x, along the tool (mm)", fontsize=7)
            ax.tick_params(labelsize=6)
    if im is not None:
        cb = fig.colorbar(im, ax=fig.axes[-2:], shrink=0.6)
        cb.set_label("indentation (mm); arrows: shear x5", fontsize=7)
    ax = fig.add_subplot(gs[-1, :])
    s = np.arange(len(ticks)) / 30
    ax.plot(s, [t["force"] for t in ticks], label="grip force (N)")
    ax.fill_between(s, 0, [t["contact"] for t in ticks], step="post", alpha=0.2, label="contact")
    ax.fill_between(s, 0, [2 * t["slip"] for t in ticks], step="post", alpha=0.6, color="red", label="slip")
    for i in rows:
        ax.axvline(i / 30, color="grey", lw=0.5)
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(name.replace("_", " "), fontsize=11)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.png"
    fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("sheets"))
    ap.add_argument("--only", choices=sorted(SHEETS), nargs="*")
    args = ap.parse_args(argv)
    for name in args.only or SHEETS:
        ticks, grids, taxels = record(*SHEETS[name])
        print(draw(name, ticks, grids, taxels, args.out))


if __name__ == "__main__":
    main()
