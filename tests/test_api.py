"""The flat public API of jaxdepth: the pinned list of names and where each comes from."""
import subprocess
import sys

import jaxdepth
from jaxdepth import geometry, metrics, photometric, planes, priors, sparsification, truncnorm

EXPECTED = {
    geometry: ["backproject", "bilinear_sample", "disp_to_depth", "invert_K", "pixel_grid",
               "pose_to_matrix", "project", "warp"],
    photometric: ["min_reprojection", "normalize_disparity", "reprojection_error",
                  "smoothness", "ssim"],
    metrics: ["depth_errors", "eigen_crop_mask", "evaluate_depth", "garg_crop_mask",
              "median_scale", "valid_depth_mask"],
    truncnorm: ["depth_mode"],
    priors: ["fixed_prior", "fixed_prior_log_prob", "kl_monte_carlo", "vamp_prior_log_prob"],
    planes: ["bounded_planes", "normal_loss", "plane_to_depth", "plane_to_disparity",
             "segment_mean", "superpixel_mask_binary", "superpixel_mask_continuous",
             "superpixel_smoothness"],
}


def test_exported_names_are_pinned():
    names = sorted(n for group in EXPECTED.values() for n in group)
    assert jaxdepth.__all__ == names
    for module, group in EXPECTED.items():
        for name in group:
            assert getattr(jaxdepth, name) is getattr(module, name), name
    assert set(jaxdepth.__all__) <= set(dir(jaxdepth))
    for module in EXPECTED:
        assert getattr(jaxdepth, module.__name__.rsplit(".", 1)[1]) is module


def test_probability_modules_and_the_sparsification_name():
    """The whole truncnorm API stays reachable as a module; the uncertainty metric's public
    name is metrics.sparsification (the function of jaxdepth.sparsification)."""
    for name in ("sample", "log_prob", "cdf", "ppf", "mean", "variance", "depth_mode"):
        assert callable(getattr(jaxdepth.truncnorm, name)), name
    assert metrics.sparsification is sparsification.sparsification


def test_unknown_name_raises_attribute_error():
    try:
        jaxdepth.no_such_function  # noqa: B018
    except AttributeError as err:
        assert "no_such_function" in str(err)
    else:
        raise AssertionError("expected AttributeError")


def test_import_jaxdepth_does_not_import_jax():
    """The re-exports are lazy so numpy-only users (data workers) of the package stay jax-free."""
    code = "import sys, jaxdepth; assert 'jax' not in sys.modules; print(len(jaxdepth.__all__))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(len(jaxdepth.__all__))
