"""Play episodes of `feelworld-sim-demos` (issue 22, exploration data): the expert with structured
noise, pauses, retreats, closures on air and regrasps (`lerobot_feelworld.sim.play`).

Deterministic per seed, unlike the expert's actions, inside the arm's limits and one control
step's bound without the safety module's help, mixed in at the chosen share (none by default:
the old choice of episodes, bit for bit), recorded with their outcome and the kind "play" (which
`feelworld-convert` carries into meta/feelworld_episodes.jsonl), and they visit states the
unperturbed expert never does: the gripper closed on air, high above the object.

Tiny settings throughout (16 x 16 images, 4 x 4 or 8 x 8 taxels, tens of control steps)."""

import json

import h5py
import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from dataset_tools import imeta_layout as L  # noqa: E402
from dataset_tools import sim_demos  # noqa: E402
from lerobot_feelworld.features import (  # noqa: E402
    IMETA_Y1_ACTION_HIGH,
    IMETA_Y1_ACTION_LOW,
    IMETA_Y1_MAX_STEP_DELTA,
)
from lerobot_feelworld.sim import play as P  # noqa: E402
from lerobot_feelworld.sim.core import TwinSim  # noqa: E402
from lerobot_feelworld.sim.expert import Expert  # noqa: E402
from lerobot_feelworld.sim.model import RenderSize  # noqa: E402

# perturbations() before play existed (seed 3 / 5 / 1): play_share 0 must give exactly these.
LEGACY = {
    ("chip", 20, 0.3, 3, 0.5): [None, "slip_recover", "slip_recover", "strong", "slip_recover", None, None,
                                "slip_recover", None, "slip_recover", "weak", "slip_recover", "strong", None,
                                None, "weak", None, "slip_recover", "off_centre", "off_centre"],
    ("usb", 12, 0.3, 5, 0.5): [None, None, "misaligned", "misaligned", "misaligned", "misaligned", None, None,
                               None, None, None, None],
    ("fruit", 7, 0.5, 1, 0.5): [None, "strong", "slip_recover", "slip_recover", "strong", "off_centre", "weak"],
}  # fmt: skip


def _cfg(task="chip", steps=30, seed=0, play_share=1.0, **kw):
    return sim_demos.DemoConfig(
        task=task, steps=steps, height=16, width=16, taxels=(4, 4), seed=seed, play_share=play_share,
        failure_share=kw.pop("failure_share", 0.0), **kw,
    )  # fmt: skip


def _read(path):
    with h5py.File(path) as f:
        return {
            "attrs": dict(f.attrs),
            "action": f[L.ACTION][:],
            "state": f[L.STATE][:],
            "effort": f[L.EFFORT][:],
            "points": f[L.tactile_path("left_finger", L.POINTS)][:],
        }


@pytest.fixture(scope="module")
def sim():
    s = TwinSim("chip", image_size=RenderSize(16, 16), taxels=(4, 4))
    yield s
    s.close()


# ---------------------------------------------------------------- the mix


def test_play_share_zero_is_the_old_choice_and_the_share_is_honoured():
    for args, expected in LEGACY.items():
        assert sim_demos.perturbations(*args) == expected
        assert sim_demos.perturbations(*args, play_share=0.0) == expected
    for episodes, share in ((20, 0.25), (7, 0.5), (10, 1.0), (3, 0.1)):
        kinds = sim_demos.perturbations("chip", episodes, 0.3, 4, 0.5, play_share=share)
        assert kinds.count(P.PLAY) == round(share * episodes), (episodes, share, kinds)
        others = [k for k in kinds if k != P.PLAY]
        # failure_share applies to the episodes that are not play
        assert sum(k not in (None, "slip_recover") for k in others) == round(0.3 * len(others))
    # chosen from the seed: another seed picks other episodes
    a = sim_demos.perturbations("chip", 20, 0.3, 4, 0.5, play_share=0.25)
    b = sim_demos.perturbations("chip", 20, 0.3, 5, 0.5, play_share=0.25)
    assert [k == P.PLAY for k in a] != [k == P.PLAY for k in b]
    with pytest.raises(ValueError, match="play_share"):
        _cfg(play_share=1.5)


# ---------------------------------------------------------------- determinism, difference


@pytest.mark.e2e
def test_play_episodes_are_deterministic_per_seed_and_differ_from_the_expert(tmp_path):
    cfg = _cfg(seed=2)
    s1 = sim_demos.generate(tmp_path / "a", 2, cfg, progress=False)
    s2 = sim_demos.generate(tmp_path / "b", 2, cfg, progress=False)
    for i in range(2):
        a, b = _read(tmp_path / "a" / f"episode_{i}.hdf5"), _read(tmp_path / "b" / f"episode_{i}.hdf5")
        for key in ("action", "state", "effort", "points"):
            np.testing.assert_array_equal(a[key], b[key])
        assert a["attrs"]["play_events"] == b["attrs"]["play_events"]
        assert s1[i]["outcome"] == s2[i]["outcome"]
    # another run seed, other play
    sim_demos.generate(tmp_path / "c", 1, _cfg(seed=3), progress=False)
    c = _read(tmp_path / "c" / "episode_0.hdf5")
    assert np.abs(c["action"] - a["action"]).max() > 0.01

    # The expert on the same twin seed: the play departs from its commands.
    expert = tmp_path / "expert"
    sim_demos.generate(expert, 2, _cfg(seed=2, play_share=0.0), progress=False)
    gripper = 0.0
    for i in range(2):
        p, e = _read(tmp_path / "a" / f"episode_{i}.hdf5"), _read(expert / f"episode_{i}.hdf5")
        assert p["attrs"]["sim_seed"] == e["attrs"]["sim_seed"]
        np.testing.assert_array_equal(p["state"][0], e["state"][0])  # same start
        d = np.abs(p["action"] - e["action"])
        assert d[:, :6].max() > 0.02, d[:, :6].max()  # rad
        gripper = max(gripper, float(d[:, 6].max()))
    assert gripper > 5.0  # mm: a closure on air or a regrasp in one of them


# ---------------------------------------------------------------- limits


# Every event often (and the noise at its largest): what must stay bounded happens in each run.
BUSY = P.PlayConfig(
    pause_p=0.1, retreat_p=0.3, retreat_max=1, free_close_p=0.3, free_close_max=1, regrasp_p=1.0, loosen_p=0.3,
    intensity=(1.5, 1.5),
)  # fmt: skip


@pytest.mark.e2e
@pytest.mark.parametrize("task", ["chip", "fruit", "usb"])
def test_play_commands_stay_in_the_limits_and_the_step_bound_without_the_safety(task):
    """The play's own targets (what reaches the safety module): finite, inside IMETA_Y1's limits
    and within one step's bound of the held command, so the safety never has to bound them."""
    low, high = np.asarray(IMETA_Y1_ACTION_LOW), np.asarray(IMETA_Y1_ACTION_HIGH)
    bound = np.asarray(IMETA_Y1_MAX_STEP_DELTA)
    sim = TwinSim(task, image_size=RenderSize(16, 16), taxels=(4, 4))
    kinds = set()
    try:
        for seed, config in ((1, None), (2, BUSY), (3, BUSY)):
            sim.reset(seed)
            policy = P.PlayExpert(sim, np.random.default_rng(seed), config)
            bound_before = sim.safety.n_bound
            for _ in range(60):
                held = sim.command.copy()
                a = policy.act()
                assert a.shape == (7,) and np.all(np.isfinite(a))
                assert np.all(a >= low - 1e-9) and np.all(a <= high + 1e-9), a
                assert np.all(np.abs(a - held) <= bound + 1e-9), (a - held, bound)
                sim.step(a)
                assert np.all(np.isfinite(sim.state()))
            assert sim.safety.n_bound == bound_before  # the safety module never bound a play command
            kinds |= {e["kind"] for e in policy.events}
    finally:
        sim.close()
    expected = (
        {"pause", "retreat", "free_close", "regrasp"} if task != "usb" else {"pause", "retreat", "loosen"}
    )
    assert expected <= kinds, kinds  # the events this test relies on did happen


@pytest.mark.e2e
def test_recorded_play_streams_are_finite_and_bounded_per_tick(tmp_path):
    sim_demos.generate(tmp_path, 1, _cfg(task="fruit", steps=40, seed=1), progress=False)
    ep = _read(tmp_path / "episode_0.hdf5")
    for key in ("action", "state", "effort", "points"):
        assert np.all(np.isfinite(ep[key])), key
    assert np.all(ep["action"] >= np.asarray(IMETA_Y1_ACTION_LOW) - 1e-5)
    assert np.all(ep["action"] <= np.asarray(IMETA_Y1_ACTION_HIGH) + 1e-5)
    d = np.abs(np.diff(ep["action"], axis=0))
    assert np.all(d <= np.asarray(IMETA_Y1_MAX_STEP_DELTA) / sim_demos.TICKS_PER_STEP + 1e-5)


# ---------------------------------------------------------------- outcome and kind


@pytest.mark.e2e
def test_play_episodes_record_their_outcome_and_kind_through_the_converter(tmp_path):
    from dataset_tools.convert import ConvertConfig, convert
    from dataset_tools.imeta_hdf5 import ImetaHdf5Reader

    raw = tmp_path / "raw"
    cfg = _cfg(steps=6, seed=0, play_share=0.5)
    summaries = sim_demos.generate(raw, 2, cfg, progress=False)
    assert sorted(s["perturbation"] for s in summaries) == ["none", P.PLAY]
    reader = ImetaHdf5Reader()
    for s in summaries:
        path = raw / f"episode_{s['episode']}.hdf5"
        with h5py.File(path) as f:
            assert f.attrs["outcome"] == s["outcome"] and f.attrs["perturbation"] == s["perturbation"]
            events = json.loads(f.attrs["play_events"]) if s["perturbation"] == P.PLAY else None
            assert (sim_demos.ATTR_PLAY_EVENTS in f.attrs) == (s["perturbation"] == P.PLAY)
        if events is not None:
            assert events and all(e["kind"] in P.EVENT_KINDS and 0 <= e["step"] < cfg.steps for e in events)
        assert reader.read(path).outcome["perturbation"] == s["perturbation"]
    root = tmp_path / "ds"
    convert(ConvertConfig(raw_dir=raw, repo_id="t/play", root=root, vcodec="h264", progress=False))
    lines = [json.loads(x) for x in (root / "meta" / "feelworld_episodes.jsonl").read_text().splitlines()]
    by_source = {line["source"].rsplit("/", 1)[-1]: line for line in lines}
    for s in summaries:
        line = by_source[f"episode_{s['episode']}.hdf5"]
        assert line["perturbation"] == s["perturbation"] and line["outcome"] == s["outcome"]


@pytest.mark.e2e
def test_the_cli_takes_play_share_and_its_table_has_a_play_row(tmp_path, capsys):
    out = tmp_path / "raw"
    sim_demos.main(
        ["--task", "chip", "--episodes", "2", "--out", str(out), "--steps", "6", "--play-share", "0.5",
         "--failure-share", "0", "--height", "16", "--width", "16", "--taxels", "4x4", "--no-progress"]
    )  # fmt: skip
    printed = capsys.readouterr().out
    rows = {r.split(" | ")[0]: r for r in printed.splitlines() if " | " in r}
    assert rows["play"].startswith("play | 1 | ") and rows["none"].startswith("none | 1 | ")
    assert rows["all"].startswith("all | 2 | ")
    written = json.loads((out / "sim_demos.json").read_text())
    assert sorted(e["perturbation"] for e in written["episodes"]) == ["none", "play"]
    assert written["config"]["play_share"] == 0.5


# ---------------------------------------------------------------- states the expert never visits


def _run(sim, policy, steps):
    """Per tick: measured opening (mm), contact, tool height above the object (m)."""
    rows = []

    def on_tick(s, cmd):
        rows.append((float(s.state()[6]), s.contact(), float(s.tcp()[0][2] - s.task.object_pos(s.data)[2])))

    for _ in range(steps):
        sim.step(policy.act(), on_tick)
    return np.array(rows)


@pytest.mark.e2e
def test_play_closes_the_gripper_on_air_high_above_the_object_where_the_expert_never_does(sim):
    width = P.object_width_mm(sim.task)
    play_high, expert_free, seeds_with = 0, 0, 0
    for seed in (4, 5, 6, 7):
        sim.reset(seed)
        e = _run(sim, Expert(sim, None, np.random.default_rng(seed)), 45)
        expert_free += int(P.closed_in_free_space(e[:, 0], e[:, 1], width).sum())
        sim.reset(seed)
        p = _run(sim, P.PlayExpert(sim, np.random.default_rng(seed)), 45)
        high = P.closed_in_free_space(p[:, 0], p[:, 1], width) & (p[:, 2] > 0.02)
        play_high += int(high.sum())
        seeds_with += bool(high.any())
        # The expert keeps the gripper open above the object: never narrower than it up there.
        assert e[e[:, 2] > 0.02, 0].min() > width
    assert expert_free == 0
    assert seeds_with >= 3 and play_high >= 60, (seeds_with, play_high)  # 30 Hz ticks


@pytest.mark.e2e
def test_regrasp_opens_and_closes_again_on_the_object(sim):
    """With a regrasp certain, the grip is let go after the first grasp and taken again; the chip
    is still lifted (the expert's close on force after the play's reopening)."""
    cfg = P.PlayConfig(regrasp_p=1.0, regrasp_max=1, pause_p=0.0, retreat_p=0.0, free_close_p=0.0)
    sim.reset(5)
    policy = P.PlayExpert(sim, np.random.default_rng(5), cfg)
    contact = []
    for _ in range(70):
        sim.step(policy.act(), lambda s, c: contact.append(s.contact()))
    assert [e["kind"] for e in policy.events] == ["regrasp"]
    c = np.array(contact, int)
    rises, falls = int((np.diff(c) == 1).sum()), int((np.diff(c) == -1).sum())
    assert rises >= 2 and falls >= 1, (rises, falls)  # touched, let go, touched again
    assert sim.outcome() == "success"


def test_a_non_finite_command_is_never_sent_the_arm_holds(sim, monkeypatch, caplog):
    """Should inverse kinematics ever give NaN, the play holds the command it has (and says so)."""
    sim.reset(0)
    policy = P.PlayExpert(sim, np.random.default_rng(0))
    sim.step(policy.act())
    held = sim.command.copy()
    monkeypatch.setattr(sim, "ik", lambda *a, **k: np.full(6, np.nan))
    with caplog.at_level("WARNING", logger="lerobot_feelworld.sim.play"):
        a = policy.act()
    np.testing.assert_array_equal(a, held)
    assert "non-finite" in caplog.text
