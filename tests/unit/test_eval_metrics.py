"""Evaluation metrics against hand-computed values."""

import math

import numpy as np
import pytest
import torch

from lerobot_feelworld.eval import metrics as M


def test_psnr_of_a_known_constant_offset():
    x = torch.rand(3, 3, 16, 16, generator=torch.Generator().manual_seed(0)) * 0.8
    # |difference| = 0.1 everywhere: MSE = 0.01, PSNR = 10 log10(1 / 0.01) = 20 dB.
    assert torch.allclose(M.psnr(x + 0.1, x), torch.full((3,), 20.0), atol=1e-4)
    # With data range 255 and an offset of 5.1 (0.02 of the range): 20 log10(255 / 5.1).
    assert torch.allclose(
        M.psnr(x * 255 + 5.1, x * 255, 255.0), torch.full((3,), 20 * math.log10(50.0)), atol=1e-3
    )
    assert torch.allclose(M.mae(x + 0.1, x), torch.full((3,), 0.1), atol=1e-6)


def test_ssim_identical_is_one_and_known_cases():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(2, 3, 20, 24, generator=g)
    assert torch.allclose(M.ssim(x, x), torch.ones(2), atol=1e-6)
    # Two constant images a and b: SSIM = (2ab + C1) / (a^2 + b^2 + C1) (no variance).
    a, b = 0.3, 0.6
    c1 = 0.01**2
    want = (2 * a * b + c1) / (a * a + b * b + c1)
    got = M.ssim(torch.full((1, 1, 16, 16), a), torch.full((1, 1, 16, 16), b))
    assert got.item() == pytest.approx(want, abs=1e-5)
    # Noise lowers SSIM; a negated contrast gives a negative one.
    assert M.ssim((x + 0.3 * torch.randn(x.shape, generator=g)).clamp(0, 1), x).max() < 0.9
    assert M.ssim(1 - x, x).max() < 0
    # Images smaller than the 11-pixel window still work (window shrinks to 5).
    small = torch.rand(1, 3, 5, 6, generator=g)
    assert M.ssim(small, small).item() == pytest.approx(1.0, abs=1e-6)


def test_ssim_global_matches_formula():
    g = torch.Generator().manual_seed(2)
    x, y = torch.randn(1, 1, 4, 4, generator=g), torch.randn(1, 1, 4, 4, generator=g)
    xs, ys = x.flatten(), y.flatten()
    L = 3.0
    c1, c2 = (0.01 * L) ** 2, (0.03 * L) ** 2
    mx, my = xs.mean(), ys.mean()
    vx, vy = xs.var(unbiased=False), ys.var(unbiased=False)
    cxy = ((xs - mx) * (ys - my)).mean()
    want = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
    assert M.ssim_global(x, y, L).item() == pytest.approx(want.item(), rel=1e-5)


def test_latent_maps_split_views_in_order():
    # 2 views x 2x2 tokens, D = 3: token s of view v holds value 10 v + s.
    tokens = torch.tensor([[[10.0 * v + s] * 3 for v in range(2) for s in range(4)]])
    maps = M.latent_maps(tokens, n_views=2)
    assert maps.shape == (2, 3, 2, 2)
    assert maps[1, 0].flatten().tolist() == [10.0, 11.0, 12.0, 13.0]
    with pytest.raises(ValueError, match="square token grid"):
        M.latent_maps(torch.zeros(1, 6, 3), n_views=2)
    m = M.latent_image_metrics(tokens + 0.5, tokens, n_views=2, data_range=5.0)
    assert m["l1"].item() == pytest.approx(0.5)
    assert m["psnr"].item() == pytest.approx(10 * math.log10(25 / 0.25), abs=1e-4)


def test_chamfer_of_known_clouds():
    a = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]])
    b = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [1, 2, 0]]])
    # a -> b: both points match (0); b -> a: 0, 0, 2 -> mean 2/3.
    assert M.chamfer(a, b).item() == pytest.approx(2 / 3)
    assert M.chamfer(b, b).item() == 0.0
    shifted = a + torch.tensor([0.0, 0.0, 3.0])
    assert M.chamfer(a, shifted).item() == pytest.approx(6.0)


def test_frechet_distance_closed_form_and_samples():
    mu1, mu2 = np.array([0.0, 1.0]), np.array([2.0, -1.0])
    s1, s2 = np.diag([1.0, 4.0]), np.diag([9.0, 1.0])
    # Diagonal covariances: |mu1 - mu2|^2 + sum(s1 + s2 - 2 sqrt(s1 s2)) = 8 + (1 + 9 - 6) + (4 + 1 - 4).
    assert M.frechet_distance(mu1, s1, mu2, s2) == pytest.approx(8 + 4 + 1, abs=1e-8)
    assert M.frechet_distance(mu1, s1, mu1, s1) == pytest.approx(0.0, abs=1e-8)
    # From samples (an injected "feature extractor" that is the identity) the estimate converges.
    rng = np.random.default_rng(0)
    a = rng.normal(mu1, np.sqrt(np.diag(s1)), size=(200_000, 2))
    b = rng.normal(mu2, np.sqrt(np.diag(s2)), size=(200_000, 2))
    assert M.frechet_from_features(torch.tensor(a), torch.tensor(b)) == pytest.approx(13.0, rel=0.01)


def test_frechet_metric_uses_the_injected_extractor():
    calls = []

    def extractor(x):  # features: per-image mean and std
        calls.append(x.shape[0])
        return torch.stack([x.mean(dim=(1, 2, 3)), x.std(dim=(1, 2, 3))], dim=1)

    g = torch.Generator().manual_seed(0)
    x = torch.rand(10, 3, 8, 8, generator=g)
    assert M.frechet_metric(extractor, x, x, batch=4) == pytest.approx(0.0, abs=1e-6)
    assert calls == [4, 4, 2, 4, 4, 2]
    assert M.frechet_metric(extractor, x + 1.0, x) == pytest.approx(1.0, abs=1e-4)  # mean shift of 1


def test_binary_classification_by_hand():
    t = [0, 0, 1, 1, 1, 0, 1, 0]
    p = [0, 1, 1, 1, 0, 0, 1, 0]
    m = M.binary_classification(t, p)
    # tp 3, fp 1, fn 1, tn 3.
    assert (m["tp"], m["fp"], m["fn"], m["tn"]) == (3, 1, 1, 3)
    assert m["accuracy"] == pytest.approx(6 / 8)
    assert m["precision"] == pytest.approx(3 / 4) and m["recall"] == pytest.approx(3 / 4)
    assert m["f1"] == pytest.approx(0.75)
    none = M.binary_classification([0, 0], [0, 0])
    assert none["f1"] is None and none["precision"] is None and none["accuracy"] == 1.0


def test_onset_offset_errors_on_hand_made_sequences():
    true = np.array([0, 0, 0, 1, 1, 1, 0, 0])  # onset at 3, offset at 6
    pred = np.array([0, 0, 0, 0, 0, 1, 1, 1])  # onset at 5, no offset
    assert M.onsets(true).tolist() == [3] and M.offsets(true).tolist() == [6]
    on = M.transition_errors([true], [pred], "onset")
    off = M.transition_errors([true], [pred], "offset")
    assert on == {"mean": 2.0, "events": 1, "matched": 1, "missed": 0}
    assert off["mean"] is None and off["missed"] == 1
    # Two episodes: errors 2 and 0 -> mean 1; nearest predicted onset is chosen.
    true2 = np.array([0, 1, 1, 0, 0, 1])
    pred2 = np.array([0, 1, 0, 0, 1, 1])
    on2 = M.transition_errors([true, true2], [pred, pred2], "onset")
    assert on2["events"] == 3 and on2["mean"] == pytest.approx((2 + 0 + 1) / 3)


def test_phase_masks():
    c = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 0, 0, 0])  # onset 4, offset 9
    ph = M.phase_masks(c, window=1)
    assert np.flatnonzero(ph["transition"]).tolist() == [3, 4, 5, 8, 9, 10]
    assert np.flatnonzero(ph["free_space"]).tolist() == [0, 1, 2, 11]
    assert np.flatnonzero(ph["in_contact"]).tolist() == [6, 7]


def test_missing_weights_never_download(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    assert M.resolve_weights(M.LPIPS_ALEX, None) is None  # absent: skipped, no download
    assert "alexnet-owt-7be5be79.pth" in M.missing_reason(M.LPIPS_ALEX)
    with pytest.raises(M.WeightsMissing, match="alexnet-owt-7be5be79.pth.*download.pytorch.org"):
        M.resolve_weights(M.LPIPS_ALEX, tmp_path / "nope.pth")
    cached = tmp_path / "hub" / "checkpoints" / M.FID_INCEPTION.filename
    cached.parent.mkdir(parents=True)
    cached.write_bytes(b"x")
    assert M.resolve_weights(M.FID_INCEPTION, None) == cached


@pytest.mark.e2e  # slow (seconds): CI runs it, the fast lane does not
def test_lpips_loads_the_backbone_from_the_given_file(tmp_path):
    torchvision = pytest.importorskip("torchvision")
    alex = torchvision.models.alexnet(weights=None)  # stands in for the downloaded file
    path = tmp_path / M.LPIPS_ALEX.filename
    torch.save(alex.state_dict(), path)
    metric = M.LPIPSMetric(path)
    assert torch.equal(metric.model.net.slice1[0].weight, alex.features[0].weight)
    assert torch.equal(getattr(metric.model.net.slice5, "10").weight, alex.features[10].weight)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, 64, 64, generator=g)
    assert torch.allclose(metric(x, x), torch.zeros(2), atol=1e-6)
    assert (metric(x, (x + 0.3 * torch.randn(x.shape, generator=g)).clamp(0, 1)) > 0).all()
    bad = tmp_path / "bad.pth"
    torch.save({"w": torch.zeros(1)}, bad)
    with pytest.raises(ValueError, match="not a torchvision AlexNet"):
        M.LPIPSMetric(bad)
