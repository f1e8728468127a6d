"""jaxdepth.sparsification against an independent brute-force loop and known-answer cases."""
import numpy as np
import pytest
from PIL import Image

from jaxdepth import sparsification as sp


def make_image(rng, n, noise=0.2):
    gt = rng.uniform(1.0, 80.0, n)
    pred = gt * np.exp(rng.normal(0.0, noise, n))
    return gt, pred


def brute_force(gt, pred, uncertainty, metric):
    """Plain loops, for N = 50 m + 1 pixels with distinct values: step t's percentile then
    falls exactly on a pixel, so it keeps all but the m t most uncertain (sorting, no
    np.percentile). Areas by explicit trapezoids of width 1/50."""
    n = len(gt)
    m = (n - 1) // 50
    assert m * 50 + 1 == n

    def err(i):
        if metric == "abs_rel":
            return abs(gt[i] - pred[i]) / gt[i]
        if metric == "rmse":
            return (gt[i] - pred[i]) ** 2
        return max(gt[i] / pred[i], pred[i] / gt[i])

    def value(idx):
        total = 0.0
        for i in idx:
            e = err(i)
            total += (e >= 1.25) if metric == "a1" else e
        mean = total / len(idx)
        return mean ** 0.5 if metric == "rmse" else mean

    def curve(key):
        order = sorted(range(n), key=lambda i: -key[i])  # most uncertain first
        return [value(order[m * t:]) for t in range(50)] + [0.0]

    def area(c):
        return sum((c[t] + c[t + 1]) / 2 * (1 / 50) for t in range(50))

    c = curve(uncertainty)
    o = curve([err(i) for i in range(n)])
    return c, o, area(c) - area(o), value(range(n)) - area(c)


@pytest.mark.parametrize("metric", sp.METRICS)
def test_matches_brute_force(metric):
    rng = np.random.default_rng(0)
    gt, pred = make_image(rng, 501)
    unc = np.abs(np.log(pred / gt)) + rng.uniform(0, 0.3, gt.size)  # informative, noisy
    got = sp.sparsification(gt, pred, unc, metric)
    curve, oracle, ause, aurg = brute_force(gt, pred, unc, metric)
    assert got["curve"].shape == (51,) and got["oracle"].shape == (51,)
    np.testing.assert_allclose(got["curve"], curve, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got["oracle"], oracle, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose([got["ause"], got["aurg"]], [ause, aurg], rtol=1e-10, atol=1e-14)
    assert got["curve"][-1] == 0.0 and got["ause"] >= 0 and got["aurg"] > 0


def test_ties_with_the_threshold_are_kept():
    """Constant uncertainty: every percentile equals it, so every step keeps all pixels."""
    rng = np.random.default_rng(1)
    gt, pred = make_image(rng, 40)
    got = sp.sparsification(gt, pred, np.ones(40), "abs_rel")
    full = np.mean(np.abs(gt - pred) / gt)
    np.testing.assert_allclose(got["curve"][:50], full, rtol=1e-14)
    np.testing.assert_allclose(got["aurg"], full / 100, rtol=1e-12)  # only the final 0


@pytest.mark.parametrize("metric", sp.METRICS)
def test_oracle_uncertainty_gives_zero_ause(metric):
    rng = np.random.default_rng(2)
    gt, pred = make_image(rng, 777, noise=0.3)
    # Any increasing function of the metric's own per-pixel error ranks like the oracle.
    unc = np.log1p(sp.pixel_errors(gt, pred, metric))
    got = sp.sparsification(gt, pred, unc, metric)
    np.testing.assert_allclose(got["curve"], got["oracle"], rtol=1e-14)
    assert abs(got["ause"]) < 1e-12


@pytest.mark.parametrize("metric", sp.METRICS)
def test_random_uncertainty_gives_no_gain(metric):
    """AURG of a random ranking averages to the 1 % that the appended final 0 contributes."""
    rng = np.random.default_rng(3)
    results, full = [], []
    for _ in range(40):
        gt, pred = make_image(rng, 600, noise=0.25)
        results.append(sp.sparsification(gt, pred, rng.uniform(size=gt.size), metric))
        full.append(results[-1]["curve"][0])
    avg = sp.sparsification_average(results)
    spread = np.std([r["aurg"] for r in results]) / np.sqrt(len(results))
    assert abs(avg["aurg"] - 0.01 * np.mean(full)) < 4 * spread + 1e-12
    assert abs(avg["aurg"]) < 0.05 * np.mean(full)


@pytest.mark.parametrize("metric", sp.METRICS)
def test_anti_correlated_uncertainty_gives_negative_aurg(metric):
    rng = np.random.default_rng(4)
    gt, pred = make_image(rng, 900, noise=0.3)
    informative = sp.sparsification(gt, pred, sp.pixel_errors(gt, pred, metric), metric)
    anti = sp.sparsification(gt, pred, -sp.pixel_errors(gt, pred, metric), metric)
    assert anti["aurg"] < 0 < informative["aurg"]
    assert anti["ause"] > informative["ause"]


def test_a1_is_evaluated_as_its_complement():
    """Half the pixels off by a factor 2 (bad), half exact: 1 - a1 = 0.5 on the full image;
    ranking the bad ones first removes them linearly, reaching 0 at 50 %."""
    n = 1001
    gt = np.full(n, 10.0)
    bad = np.arange(n) < 500
    # Distinct ratios, so that the oracle's ranking has no ties (tied pixels are all kept).
    pred = np.where(bad, 20.0, 10.0) * (1 + 1e-6 * np.arange(n))
    unc = np.where(bad, 2.0, 1.0) + np.arange(n) * 1e-9   # bad pixels first
    got = sp.sparsification(gt, pred, unc, "a1")
    keep = n - 20 * np.arange(50)                          # pixels kept at step t
    expected = np.maximum(500 - 20 * np.arange(50), 0) / keep
    np.testing.assert_allclose(got["curve"][:50], expected, rtol=1e-12)
    assert got["curve"][0] == pytest.approx(500 / n)
    np.testing.assert_allclose(got["curve"], got["oracle"], atol=1e-15)
    assert got["ause"] == pytest.approx(0.0, abs=1e-15)


def test_rmse_is_root_of_mean_square_on_kept_pixels():
    gt = np.array([1.0, 2.0, 3.0, 4.0] * 25 + [5.0])
    pred = gt + np.array([0.1, -0.2, 0.3, -0.4] * 25 + [0.5])
    unc = np.arange(101, dtype=float)          # the last pixels are the most uncertain
    got = sp.sparsification(gt, pred, unc, "rmse")
    sq = (gt - pred) ** 2
    for t in (0, 1, 25, 49):
        np.testing.assert_allclose(got["curve"][t], np.sqrt(np.mean(sq[:101 - 2 * t])))


def test_average_and_input_errors():
    rng = np.random.default_rng(5)
    imgs = [make_image(rng, 101) for _ in range(3)]
    res = [sp.sparsification(g, p, rng.uniform(size=101), "abs_rel") for g, p in imgs]
    avg = sp.sparsification_average(res)
    np.testing.assert_allclose(avg["curve"], np.mean([r["curve"] for r in res], 0))
    assert avg["ause"] == pytest.approx(np.mean([r["ause"] for r in res]))
    with pytest.raises(ValueError, match="metric"):
        sp.sparsification(*imgs[0], np.ones(101), "sq_rel")
    with pytest.raises(ValueError, match="same non-zero length"):
        sp.sparsification(imgs[0][0], imgs[0][1], np.ones(100), "rmse")
    with pytest.raises(ValueError, match="uncertainty has non-finite"):
        sp.sparsification(*imgs[0], np.full(101, np.nan), "rmse")
    with pytest.raises(ValueError, match="gt must be > 0"):
        sp.sparsification(np.zeros(101), imgs[0][1], np.ones(101), "rmse")
    with pytest.raises(ValueError, match="1-D"):
        sp.sparsification(np.ones((2, 3)), np.ones((2, 3)), np.ones((2, 3)), "rmse")
    with pytest.raises(ValueError, match="no per-image"):
        sp.sparsification_average([])


def test_plot_writes_png(tmp_path):
    rng = np.random.default_rng(6)
    gt, pred = make_image(rng, 201)
    curves = {}
    for name, unc in (("informative", np.abs(pred - gt)), ("random", rng.uniform(size=201))):
        r = sp.sparsification(gt, pred, unc, "abs_rel")
        curves[name] = (r["curve"], r["oracle"])
    path = sp.plot_sparsification(curves, tmp_path / "sparsification.png", title="abs_rel")
    with Image.open(path) as img:
        assert img.format == "PNG" and img.size == (500, 360)
        assert len(set(np.asarray(img.convert("L")).ravel().tolist())) > 10  # not blank
    with pytest.raises(ValueError, match="expected"):
        sp.plot_sparsification({"bad": (np.zeros(50), np.zeros(51))}, tmp_path / "x.png")
