"""feelworld-eval, its decoders and the gated-contribution probe on tiny checkpoints built in
process (random-initialised, untrained: these tests check the wiring and the arithmetic)."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_feelworld import features as F
from lerobot_feelworld.eval import cli
from lerobot_feelworld.eval import evaluate as E
from lerobot_feelworld.eval.decoders import PointCloudEncoder, TactileDecoder, VisualDecoder, save_module
from lerobot_feelworld.eval.probes import GatedContribution
from lerobot_feelworld.world_model.encoders import TactileEncoder

from helpers import CAMERAS, IMAGE_HW, N_POINTS, SENSORS, tiny_config
from tiny_dataset import write_tiny_dataset

REPO = "local/tiny_feelworld"
ROOT = Path(__file__).resolve().parents[2]


def make_checkpoint(path: Path, ds_root: Path, cameras=CAMERAS, sensors=SENSORS, **overrides) -> Path:
    """A saved, untrained FeelWorld checkpoint with the dataset's statistics and pre-processor."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
    from lerobot_feelworld.processor_feelworld import make_feelworld_pre_post_processors

    meta = LeRobotDataset(REPO, root=ds_root, video_backend="pyav").meta
    inputs = {F.image_key(c): PolicyFeature(FeatureType.VISUAL, (3, *IMAGE_HW)) for c in cameras}
    inputs[F.STATE_KEY] = PolicyFeature(FeatureType.STATE, (7,))
    for s in sensors:
        inputs[F.tactile_key(s)] = PolicyFeature(FeatureType.STATE, (N_POINTS, 3))
    # Trained with labels (a dataset without them is evaluated in one test).
    inputs[F.CONTACT_KEY] = PolicyFeature(FeatureType.STATE, (1,))
    inputs[F.SLIP_KEY] = PolicyFeature(FeatureType.STATE, (1,))
    cfg = tiny_config(input_features=inputs, **overrides)
    stats = {k: {n: torch.as_tensor(v) for n, v in st.items()} for k, st in meta.stats.items()}
    policy = FeelWorldPolicy(cfg, dataset_stats=stats).eval()
    pre, post = make_feelworld_pre_post_processors(cfg, dataset_stats=stats)
    if (
        policy.model.use_hierarchical
        and F.CONTACT_KEY in meta.features
        and (cameras, sensors) == (CAMERAS, SENSORS)
    ):
        _steep_contact_head(policy, pre, ds_root)
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    return path


def _steep_contact_head(policy, pre, ds_root: Path) -> None:
    """An untrained contact head says ~0.5 everywhere, always on one side of the threshold. A
    steep head centred on episode 0's one-step logits makes the thresholded predictions differ
    from frame to frame, so that tests can tell frames apart."""
    from lerobot_feelworld.eval import data as D

    ds = D.open_dataset(REPO, ds_root, episodes=[0])
    raw = D.episode_tensors(ds, list(ds.meta.features))
    frames, actions = E.episode_frames(policy, pre, E.Episode(0, raw, None, None), "cpu")
    c = policy.config.n_context
    head = policy.model.contact_head.net[2]
    with torch.no_grad():
        head.weight.mul_(300.0)
        ctx, past, plan = E.windows(frames, actions, list(range(len(raw[F.STATE_KEY]) - c)), c, 1)
        logits = policy.model.rollout(ctx, past, plan).contact_logit
        mid = logits.flatten().sort().values
        k = len(mid) // 2
        head.bias.sub_((mid[k - 1] + mid[k]) / 2)  # halfway between the middle logits: none sits at 0


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    base = tmp_path_factory.mktemp("eval")
    ds = write_tiny_dataset(base / "tiny", episodes=2, frames=12)
    return {
        "base": base,
        "ds": ds,
        "full": make_checkpoint(base / "full", ds),
        "visual_only": make_checkpoint(
            base / "visual_only", ds, ablation="visual_only", planner_cost="visual_only"
        ),
    }


def _untrained_decoder(policy, path: Path, image_hw: tuple[int, int]) -> Path:
    """A small random visual decoder for `policy`'s encoder (32-d tokens, 4 per view, 2 views), saved
    as feelworld-train-decoder saves one."""
    dec = VisualDecoder(32, 4, 2, image_hw, patch=8, dim=16, depth=1, heads=2)
    cfg = {"latent_dim": 32, "n_tokens": 4, "n_views": 2, "image_hw": list(image_hw), "patch": 8, "dim": 16,
           "depth": 1, "heads": 2, "cameras": list(CAMERAS)}  # fmt: skip
    save_module(dec, path, "feelworld_visual_decoder", cfg, policy.vision_encoder.fingerprint())
    return path


def _eval(work, out: Path, *extra, ckpts=("full", "visual_only")) -> dict:
    cli.main(
        [
            "--policy-path",
            *(str(work[c]) for c in ckpts),
            "--dataset-root",
            str(work["ds"]),
            "--repo-id",
            REPO,
            "--out",
            str(out),
            "--horizons",
            "1",
            "2",
            "4",
            *extra,
        ]
    )
    return json.loads((out / "report.json").read_text())


def test_entry_points_are_declared():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["feelworld-eval"] == "lerobot_feelworld.eval.cli:main"
    assert scripts["feelworld-train-decoder"] == "lerobot_feelworld.eval.train_decoder:main"
    assert scripts["feelworld-pretrain-tactile"] == "lerobot_feelworld.eval.pretrain_tactile:main"


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_eval_without_decoders_reports_latent_contact_and_skips(work, tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "empty_hub"))
    rep = _eval(work, tmp_path / "out", "--table-horizon", "2", "--transition-window", "1")
    full = rep["checkpoints"]["full"]["result"]
    vis = rep["checkpoints"]["visual_only"]["result"]
    # --table-horizon and --transition-window reach the tables.
    assert full["table1"]["horizon"] == 2 and full["table2"]["transition_window"] == 1
    assert full["table1"]["latent_l1"] == full["horizons"]["2"]["latent_l1"]
    # Latent metrics at every horizon; windows: C = 3, 12 frames -> 12 - 3 - h + 1 per episode.
    for h in (1, 2, 4):
        assert full["horizons"][str(h)]["windows"] == 2 * (12 - 3 - h + 1)
        assert full["horizons"][str(h)]["latent_l1"] > 0
        assert np.isfinite(full["horizons"][str(h)]["latent_psnr"])
    # Contact metrics for both: the visual-only baseline's contact head reads visual tokens
    # (Table II's visual-only onset error); it has no slip head and says so.
    assert full["contact"]["n"] == 2 * (12 - 3) and 0 <= full["contact"]["accuracy"] <= 1
    assert vis["contact"]["n"] == 2 * (12 - 3) and "contact" not in vis["skipped"]
    assert "no slip head" in vis["skipped"]["slip"] and "slip" not in vis
    assert "tactile_latent_l1" not in vis["horizons"]["1"]
    # No decoders, no weights: every skipped metric is named with its reason; nothing is invented.
    text = " ".join(rep["skipped"])
    for what in ("LPIPS", "FID", "FVD", "pixel", "Chamfer"):
        assert what in text
    assert "lpips" not in full["table1"] and "pixel_psnr" not in full["table1"]
    md = (tmp_path / "out" / "report.md").read_text()
    assert "## Table I" in md and "## Table IV" in md and "no slip head" in md
    for fig in rep["figures"]:
        assert (tmp_path / "out" / fig).stat().st_size > 1000
    assert "horizons.png" in rep["figures"] and "timeline_full_ep0.png" in rep["figures"]
    # Gated contribution: zero where the gate is 0 (free space), positive in contact.
    g = full["gate_contribution"]["cam_high"]
    assert g["mean_free_space"] == 0.0 and g["mean_in_contact"] > 0
    assert "gate_contribution" in vis["skipped"]


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_horizon_one_matches_teacher_forcing(work, tmp_path):
    """Step 1 of each rollout window is the prediction of frame t0 + C; the uncached
    teacher-forcing path over the same frames gives the same latent error."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.eval import data as D
    from lerobot_feelworld.eval import metrics as M
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    rep = _eval(work, tmp_path / "out", ckpts=("full",))
    policy = FeelWorldPolicy.from_pretrained(work["full"]).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(work["full"]))
    errors, probs, labels = [], [], []
    for e in (0, 1):
        ds = D.open_dataset(REPO, work["ds"], episodes=[e])
        raw = D.episode_tensors(ds, list(ds.meta.features))
        ep = E.Episode(e, raw, raw[F.CONTACT_KEY].numpy().astype(int), raw[F.SLIP_KEY].numpy().astype(int))
        frames, actions = E.episode_frames(policy, pre, ep, "cpu")
        c = policy.config.n_context
        for t0 in range(12 - c):
            sl = frames.slice(slice(t0, t0 + c + 1))
            with torch.no_grad():
                tf = policy.model.teacher_forcing(sl, actions[:, t0 : t0 + c])
            errors.append(float(M.mae(tf.visual[:, -1], frames.visual[:, t0 + c])))
            probs.append(float(torch.sigmoid(tf.contact_logit[0, -1])))
            labels.append(int(raw[F.CONTACT_KEY][t0 + c]))
    res = rep["checkpoints"]["full"]["result"]
    assert res["horizons"]["1"]["latent_l1"] == pytest.approx(np.mean(errors), rel=1e-4)
    # The one-step contact predictions of the timelines and Table IV, frame by frame.
    timeline = res["timelines"]["0"]["contact_pred"] + res["timelines"]["1"]["contact_pred"]
    assert np.allclose(timeline, probs, atol=1e-5)
    pred = (np.array(probs) >= 0.5).astype(int)
    assert 0 < pred.sum() < len(pred) and 0 < sum(labels) < len(labels)
    want = M.binary_classification(labels, pred)
    assert {k: res["contact"][k] for k in want} == pytest.approx(want)


@pytest.mark.e2e
def test_camera_or_sensor_mismatch_is_refused(work, tmp_path):
    wrong_cam = make_checkpoint(tmp_path / "cam", work["ds"], cameras=("cam_high", "cam_right_wrist"))
    with pytest.raises(SystemExit, match=r"reads cameras .*cam_right_wrist.*missing \['cam_right_wrist'\]"):
        cli.main(["--policy-path", str(wrong_cam), "--dataset-root", str(work["ds"]), "--repo-id", REPO,
                  "--out", str(tmp_path / "o"), "--horizons", "1"])  # fmt: skip
    wrong_sensor = make_checkpoint(tmp_path / "sensor", work["ds"], sensors=("thumb", "left_finger"))
    with pytest.raises(SystemExit, match=r"tactile sensors .*missing \['thumb'\]"):
        cli.main(["--policy-path", str(wrong_sensor), "--dataset-root", str(work["ds"]), "--repo-id", REPO,
                  "--out", str(tmp_path / "o"), "--horizons", "1"])  # fmt: skip


def test_horizon_longer_than_the_episodes_is_refused_before_the_run(work, tmp_path):
    with pytest.raises(
        SystemExit, match=r"at least n_context \+ 20 = 23 frames.*longest selected episode has 12"
    ):
        _eval(work, tmp_path / "o", "--horizons", "20")
    assert not (tmp_path / "o" / "report.json").exists()


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_checkpoints_with_different_encoders_cannot_share_a_decoder(work, tmp_path):
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    other = make_checkpoint(tmp_path / "seed1", work["ds"], encoder_seed=1)
    pol = FeelWorldPolicy.from_pretrained(work["full"])
    path = _untrained_decoder(pol, tmp_path / "dec.safetensors", (24, 32))
    with pytest.raises(SystemExit, match="different encoders cannot share one decoder"):
        cli.main(["--policy-path", str(work["full"]), str(other), "--dataset-root", str(work["ds"]),
                  "--repo-id", REPO, "--out", str(tmp_path / "o"), "--horizons", "1", "--decoder", str(path)])  # fmt: skip
    # With matching encoders the decoder gives pixel metrics (an untrained decoder: values only
    # have to be finite and in range).
    rep = _eval(work, tmp_path / "ok", "--decoder", str(path), ckpts=("full",))
    t1 = rep["checkpoints"]["full"]["result"]["horizons"]["1"]
    assert 0 < t1["pixel_mae"] < 1 and np.isfinite(t1["pixel_psnr"]) and -1 <= t1["pixel_ssim"] <= 1
    assert "frames.png" in rep["figures"]


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_dataset_without_labels_skips_contact_metrics(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "nolabels"
    feats = F.build_features({c: IMAGE_HW for c in CAMERAS}, {s: N_POINTS for s in SENSORS})
    feats = {k: v for k, v in feats.items() if k not in F.LABEL_KEYS}
    ds = LeRobotDataset.create(repo_id=REPO, fps=6, features=feats, root=root, robot_type="imeta_y1")
    rng = np.random.default_rng(0)
    try:
        for _ in range(2):
            for _t in range(10):
                frame = {"task": "t", F.STATE_KEY: rng.normal(size=7).astype(np.float32),
                         F.ACTION_KEY: rng.normal(size=7).astype(np.float32)}  # fmt: skip
                for c in CAMERAS:
                    frame[F.image_key(c)] = rng.integers(0, 255, size=(*IMAGE_HW, 3), dtype=np.uint8)
                for s in SENSORS:
                    frame[F.tactile_key(s)] = rng.normal(size=(N_POINTS, 3)).astype(np.float32)
                ds.add_frame(frame)
            ds.save_episode()
    finally:
        ds.finalize()
    # A model trained elsewhere (with labels) evaluated on this unlabelled dataset.
    no_gate = make_checkpoint(tmp_path / "ng", root, ablation="no_gate")
    full = make_checkpoint(tmp_path / "full", root, ablation="full", planner_cost="visual_only")
    out = tmp_path / "out"
    cli.main(["--policy-path", str(no_gate), str(full), "--names", "no_gate", "full", "--dataset-root", str(root),
              "--repo-id", REPO, "--out", str(out), "--horizons", "1", "2"])  # fmt: skip
    rep = json.loads((out / "report.json").read_text())
    ng = rep["checkpoints"]["no_gate"]["result"]
    assert "no 'observation.contact' labels" in ng["skipped"]["contact"]
    assert "contact" not in ng and "table2" not in ng and ng["horizons"]["1"]["latent_l1"] > 0
    assert "gates its observed frames with contact labels" in rep["checkpoints"]["full"]["error"]
    assert any("no 'observation.contact' labels" in s for s in rep["skipped"])
    assert "not evaluated" in (out / "report.md").read_text()


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_feelworld_eval_runs_as_a_module(work, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "lerobot_feelworld.eval.cli", "--policy-path", str(work["full"]), "--dataset-root",
         str(work["ds"]), "--repo-id", REPO, "--out", str(tmp_path / "o"), "--horizons", "50"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("feelworld-eval: --horizons up to 50") and "Traceback" not in proc.stderr


def test_pretrained_tactile_encoder_loads_into_the_policy_encoder(tmp_path):
    enc = PointCloudEncoder(16, 32)
    path = tmp_path / "enc.safetensors"
    save_module(enc, path, "feelworld_tactile_encoder", {}, None)
    frozen = TactileEncoder(16, 32, weights=path)  # raises on missing / unexpected keys
    pts = torch.randn(5, N_POINTS, 3) * 4
    assert torch.allclose(frozen(pts), enc(pts), atol=1e-6)
    dec = TactileDecoder(16, N_POINTS, hidden=32)
    assert dec(enc(pts)).shape == (5, N_POINTS, 3)


def test_gated_contribution_is_the_gated_update_norm_per_view():
    from lerobot_feelworld.world_model.dynamics import Dynamics

    torch.manual_seed(0)
    dyn = Dynamics(visual_dim=8, n_visual_tokens=8, tactile_dim=4, n_sensors=2, state_dim=7, action_dim=7,
                   dim=16, depth=2, heads=2, mlp_ratio=2.0, window=8, mode="gated").eval()  # fmt: skip
    b, t = 2, 3
    vis, tac = torch.randn(b, t, 8, 8), torch.randn(b, t, 2, 4)
    state, act = torch.randn(b, t, 7), torch.randn(b, t, 7)
    gate = torch.tensor([[0.0, 1.0, 1.0], [1.0, 0.0, 1.0]])
    captured = []
    hook = dyn.blocks[0].visual_from_tactile.register_forward_hook(
        lambda m, a, o: captured.append(o.detach())
    )
    with torch.no_grad(), GatedContribution(dyn, n_views=2) as probe:
        y0 = dyn(vis, tac, state, act, gate)
        contrib = probe.last()
    hook.remove()
    assert contrib.shape == (b, t, 2)
    assert (contrib[gate == 0] == 0).all() and (contrib[gate == 1] > 0).all()
    # Block 0's share by hand: view 1 is tokens 4..7.
    upd0 = captured[0].view(b, t, 8, 16)
    want_v1 = (gate[..., None] * upd0[:, :, 4:].norm(dim=-1)).mean(-1)
    probe2 = GatedContribution(dyn, n_views=2)
    probe2.blocks = probe2.blocks[:1]  # block 0 only
    with torch.no_grad(), probe2:
        dyn(vis, tac, state, act, gate)
    assert torch.allclose(probe2.last()[..., 1], want_v1, atol=1e-6)
    # The hooks are gone afterwards, and they never changed the outputs.
    assert not dyn.blocks[0].visual_from_tactile._forward_hooks
    with torch.no_grad():
        assert torch.equal(dyn(vis, tac, state, act, gate)[0], y0[0])


@pytest.mark.e2e
def test_pretrain_tactile_writes_an_encoder_the_policy_loads(work, tmp_path):
    from lerobot_feelworld.eval import pretrain_tactile as PT
    from lerobot_feelworld.eval.decoders import load_tactile_decoder
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    base = ["--dataset-root", str(work["ds"]), "--repo-id", REPO, "--latent-dim", "16", "--hidden", "32"]
    PT.main([*base, "--out", str(tmp_path / "short"), "--steps", "1"])
    PT.main([*base, "--out", str(tmp_path / "long"), "--steps", "300"])
    short = json.loads((tmp_path / "short" / "pretrain_tactile.json").read_text())
    rep = json.loads((tmp_path / "long" / "pretrain_tactile.json").read_text())
    # Two episodes: the last is held out; training lowers the held-out reconstruction error.
    assert rep["train_episodes"] == [0] and rep["heldout_episodes"] == [1]
    assert rep["heldout_clouds"] == 12 * len(SENSORS)
    assert rep["chamfer_mm_heldout"] < 0.8 * short["chamfer_mm_heldout"]
    enc_path = tmp_path / "long" / PT.ENCODER_FILE
    policy = FeelWorldPolicy(tiny_config(tactile_encoder=str(enc_path)))
    _, fingerprint = load_tactile_decoder(tmp_path / "long" / PT.DECODER_FILE)
    assert policy.tactile_encoder.fingerprint() == fingerprint
    assert policy.tactile_encoder.source == str(enc_path)


@pytest.mark.e2e
def test_train_decoder_records_its_encoder_and_size(work, tmp_path):
    from lerobot_feelworld.eval import train_decoder as TD
    from lerobot_feelworld.eval.decoders import load_visual_decoder
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    out = tmp_path / "dec.safetensors"
    TD.main(["--policy-path", str(work["full"]), "--dataset-root", str(work["ds"]), "--repo-id", REPO,
             "--out", str(out), "--steps", "3", "--dim", "16", "--heads", "2", "--depth", "1",
             "--image-size", "16x24"])  # fmt: skip
    dec, cfg, enc = load_visual_decoder(out)
    assert dec.image_hw == (16, 24) and cfg["cameras"] == list(CAMERAS)
    assert enc == FeelWorldPolicy.from_pretrained(work["full"]).vision_encoder.fingerprint()
    rep = json.loads(out.with_suffix(".json").read_text())
    assert rep["heldout_episodes"] == [1] and np.isfinite(rep["reconstruction_heldout"]["psnr"])
    with pytest.raises(SystemExit, match="--image-size must be HxW"):
        TD.main(["--policy-path", str(work["full"]), "--dataset-root", str(work["ds"]), "--repo-id", REPO,
                 "--out", str(out), "--image-size", "big"])  # fmt: skip


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_injected_backbones_reach_lpips_fid_and_fvd(work, tmp_path, monkeypatch):
    """Stand-in feature extractors (not real LPIPS / FID / FVD) show the wiring: what each
    receives and where its number lands."""
    from lerobot_feelworld.eval import metrics as M
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    pol = FeelWorldPolicy.from_pretrained(work["full"])
    path = _untrained_decoder(pol, tmp_path / "dec.safetensors", (16, 24))
    seen = {"fid": [], "fvd": []}

    def feats(kind):
        def f(x):
            seen[kind].append(tuple(x.shape))
            return torch.stack([x.mean(dim=tuple(range(1, x.dim()))), x.std(dim=tuple(range(1, x.dim())))], 1)

        return f

    def fake(args, want_pixels):
        return E.Backbones(lpips=lambda a, b: M.mae(a, b), fid=feats("fid"), fvd=feats("fvd"))

    monkeypatch.setattr(cli, "load_backbones", fake)
    rep = _eval(work, tmp_path / "o", "--decoder", str(path), "--table-horizon", "2", ckpts=("full",))
    t1 = rep["checkpoints"]["full"]["result"]["table1"]
    assert t1["lpips"] == pytest.approx(t1["pixel_mae"], rel=1e-5)  # the stand-in LPIPS is the MAE
    assert np.isfinite(t1["fid"]) and t1["fid"] >= 0 and np.isfinite(t1["fvd"]) and t1["fvd"] >= 0
    assert all(s[1:] == (3, 16, 24) for s in seen["fid"])  # decoded frames at the decoder's size
    assert all(s[1:] == (4, 3, 16, 24) for s in seen["fvd"])  # clips of max(horizons) = 4 steps
    # FID features: predicted and real frames, 2 views, 2 episodes, 12 - 3 - 2 + 1 windows at horizon 2.
    assert sum(s[0] for s in seen["fid"]) == 2 * 2 * 2 * 8


# ---------------------------------------------------------------- quality gates


def _horizons(model: dict, copy: dict) -> dict:
    return {str(h): {"latent_l1": model[h], "copy_latent_l1": copy[h]} for h in model}


def test_quality_gates_pass_fail_and_incomplete():
    hs = range(1, E.GATE_HORIZON + 1)
    contact = {"f1": 0.96, "copy_last_f1": 0.95, "change_f1": 0.4, "change_copy_last_f1": 0.0}
    sens = {"ratio": 2.0, "latent_l1": {"true": 0.1, "hold": 0.2, "shuffled": 0.3}, "horizon": 6}
    good = {"horizons": _horizons({h: 0.1 for h in hs}, {h: 0.2 for h in hs}), "contact": contact,
            "action_sensitivity": sens}  # fmt: skip
    ranking = {"overall": {"spearman": {"mean": 0.65}, "spread_ratio": {"mean": 0.7}}, "states": 8, "task": "chip",
               "iterations": "all", "image_hw_source": "the checkpoint's observation.images.cam_high"}  # fmt: skip
    g = E.quality_gates(good, ranking)
    assert g["verdict"] == "pass" and g["ranking_spearman"]["states"] == 8
    # One horizon where copying the last frame does better fails the gate, and names it.
    worse = {**good, "horizons": _horizons({h: 0.3 if h == 5 else 0.1 for h in hs}, {h: 0.2 for h in hs})}
    g = E.quality_gates(worse, ranking)
    assert g["verdict"] == "fail" and g["latent_vs_copy_last"]["failed_at"] == [5]
    # Equal is not below.
    tie = {**good, "horizons": _horizons({h: 0.2 for h in hs}, {h: 0.2 for h in hs})}
    assert E.quality_gates(tie, ranking)["latent_vs_copy_last"]["pass"] is False
    copying = {**contact, "f1": 0.95, "change_f1": 0.0}  # a head that copies the last contact
    assert E.quality_gates({**good, "contact": copying}, ranking)["contact_change_f1"]["pass"] is False
    assert E.quality_gates(good, {**ranking, "overall": {"spearman": {"mean": 0.59}}})["verdict"] == "fail"
    # A report from a probe that drew the first CEM iteration only, or at an unknown size: not measured.
    for stale in ({"iterations": "first"}, {"image_hw_source": None}):
        g = E.quality_gates(good, {**ranking, **stale})["ranking_spearman"]
        assert g["pass"] is None and "rerun feelworld-ranking-probe" in g["why"] and g["spearman"] == 0.65
    # Not measured: no ranking report, horizons the episodes do not hold, no contact labels.
    g = E.quality_gates(good, None)
    assert g["verdict"] == "incomplete" and g["ranking_spearman"]["pass"] is None
    short = {"horizons": _horizons({h: 0.1 for h in range(1, 5)}, {h: 0.2 for h in range(1, 5)}),
             "skipped": {"contact": "no labels"}}  # fmt: skip
    g = E.quality_gates(short, ranking)
    assert E.GATE_HORIZON == 6 and g["latent_vs_copy_last"]["gate_horizon"] == 6
    assert g["latent_vs_copy_last"]["pass"] is None and g["latent_vs_copy_last"]["not_measured_at"] == [5, 6]
    # The gate's horizon is a setting: to +4 the short result holds it.
    assert E.quality_gates(short, ranking, gate_horizon=4)["latent_vs_copy_last"]["pass"] is True
    assert g["contact_change_f1"]["pass"] is None and g["contact_change_f1"]["why"] == "no labels"


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_eval_gates_copy_baseline_and_ranking_report(work, tmp_path):
    ranking = tmp_path / "ranking.json"
    ranking.write_text(json.dumps({"policy_path": str(work["full"]), "overall": {"spearman": {"mean": 0.7}},
                                   "iterations": "all", "image_hw_source": "test"}))  # fmt: skip
    rep = _eval(work, tmp_path / "out", "--gates", "--gate-horizon", "12", "--ranking-report", f"full={ranking}")
    assert rep["checkpoints"]["visual_only"]["gates"]["ranking_spearman"]["pass"] is None  # none given
    full = rep["checkpoints"]["full"]
    gates, res = full["gates"], full["result"]
    # 12-frame episodes, n_context 3: horizons 1..9 measured (added to --horizons 1 2 4), 10..12 not.
    lat = gates["latent_vs_copy_last"]
    assert sorted(map(int, lat["horizons"])) == list(range(1, 10)) and lat["not_measured_at"] == [10, 11, 12]
    assert lat["gate_horizon"] == 12
    assert gates["ranking_spearman"]["spearman"] == 0.7 and gates["ranking_spearman"]["pass"] is True
    assert gates["contact_change_f1"]["f1"] == res["contact"]["f1"]
    assert gates["contact_change_f1"]["copy_last_f1"] == res["contact"]["copy_last_f1"]
    assert gates["verdict"] in ("fail", "incomplete")
    # The copy-last baseline, computed here from the encoded episodes: |z[t0 + C - 1] - z[t0 + C + h - 1]|.
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.eval import data as D
    from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

    policy = FeelWorldPolicy.from_pretrained(work["full"]).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(work["full"]))
    c = policy.config.n_context
    for h in (1, 4, 9):
        errs = []
        for e in (0, 1):
            ds = D.open_dataset(REPO, work["ds"], episodes=[e])
            raw = D.episode_tensors(ds, [k for k in ds.meta.features if ds.meta.features[k]["dtype"] != "string"])
            frames, _ = E.episode_frames(policy, pre, E.Episode(e, raw, None, None), "cpu")
            v = frames.visual[0]
            errs += [float((v[t0 + c - 1] - v[t0 + c + h - 1]).abs().mean()) for t0 in range(12 - c - h + 1)]
        assert res["horizons"][str(h)]["copy_latent_l1"] == pytest.approx(np.mean(errs), rel=1e-5), h
    md = (tmp_path / "out" / "report.md").read_text()
    assert "## Quality gates before a closed loop" in md and "0.700" in md
    # Action sensitivity reaches the report: 12-frame episodes hold 3 + 6 frames, 4 windows each.
    sens = res["action_sensitivity"]
    assert sens["horizon"] == 6 and sens["windows"] == 2 * 4
    assert gates["action_sensitivity"]["latent_l1"] == sens["latent_l1"]
    assert gates["action_sensitivity"]["spread_ratio"] is None  # the report given has no spread
    assert "## Action sensitivity" in md and f"{sens['latent_l1']['hold']:.3f}" in md


@pytest.mark.e2e
def test_ranking_report_needs_gates_and_the_same_checkpoint(work, tmp_path):
    other = tmp_path / "ranking.json"
    other.write_text(json.dumps({"policy_path": str(work["visual_only"]), "overall": {}}))
    base = ["--policy-path", str(work["full"]), "--dataset-root", str(work["ds"]), "--repo-id", REPO,
            "--out", str(tmp_path / "o")]  # fmt: skip
    with pytest.raises(SystemExit, match="add --gates"):
        cli.main([*base, "--ranking-report", str(other)])
    with pytest.raises(SystemExit, match="made for checkpoint"):
        cli.main([*base, "--gates", "--ranking-report", str(other)])
    with pytest.raises(SystemExit, match="one report per --policy-path"):
        cli.main([*base, "--gates", "--ranking-report", str(other), str(other)])
    with pytest.raises(SystemExit, match="no checkpoint named 'fulll'"):
        cli.main([*base, "--gates", "--ranking-report", f"fulll={other}"])
