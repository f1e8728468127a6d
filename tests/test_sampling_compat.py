"""--sampling: jaxdepth's pixel-centre sampler and Monodepth2's sampling on PyTorch >= 1.3.

The references run in a separate PyTorch interpreter (JAXDEPTH_TORCH_PYTHON, default
<repo>/.venv-torch/bin/python; skipped without it): `F.grid_sample` on grids normalised as
Monodepth2's BackprojectDepth / Project3D do (by W - 1 and H - 1), with padding_mode="border"
and the default align_corners (False since PyTorch 1.3), or align_corners=True (the default
mode's semantics); and Monodepth2's per-scale loss (its SSIM, reprojection loss, automask
minimum and smoothness, ported line by line from its trainer.py / layers.py) on those warps.
"""
import inspect
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdepth import geometry
from jaxdepth.data.batch import Batch
from jaxdepth.objectives import monodepth2 as md2
from jaxdepth import config as cfg_lib
from jaxdepth.config import Config, ConfigError, replace

REPO = pathlib.Path(__file__).resolve().parents[1]
TORCH_PY = pathlib.Path(os.environ.get("JAXDEPTH_TORCH_PYTHON",
                                       REPO / ".venv-torch" / "bin" / "python"))
B, H, W = 2, 24, 40           # loss case (scales 0 and 1)
SB, SH, SW = 2, 12, 20        # sampler cases

# Runs under torch; reads IN.npz, writes OUT.npz. Imports no jaxdepth code.
TORCH_SCRIPT = r'''
import sys
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

torch.use_deterministic_algorithms(True)
inp = dict(np.load(sys.argv[1]))
out = {}
t = lambda k: torch.from_numpy(inp[k])


def md2_grid(pix, height, width):
    """Project3D's normalisation of (B, H', W', 2) pixel coordinates."""
    pix = pix.clone()
    pix[..., 0] /= width - 1
    pix[..., 1] /= height - 1
    return (pix - 0.5) * 2


# -- sampler on given coordinates
img, coords = t("s_img"), t("s_coords")
_, _, sh, sw = img.shape
grid = md2_grid(coords, sh, sw)
out["s_torch13"] = F.grid_sample(img, grid, padding_mode="border").numpy()
out["s_true"] = F.grid_sample(img, grid, padding_mode="border", align_corners=True).numpy()


class BackprojectDepth(nn.Module):  # monodepth2/layers.py
    def __init__(self, batch_size, height, width):
        super().__init__()
        self.batch_size, self.height, self.width = batch_size, height, width
        meshgrid = np.meshgrid(range(self.width), range(self.height), indexing="xy")
        self.id_coords = torch.from_numpy(np.stack(meshgrid, axis=0).astype(np.float32))
        self.ones = torch.ones(self.batch_size, 1, self.height * self.width)
        self.pix_coords = torch.unsqueeze(torch.stack(
            [self.id_coords[0].view(-1), self.id_coords[1].view(-1)], 0), 0)
        self.pix_coords = self.pix_coords.repeat(batch_size, 1, 1)
        self.pix_coords = torch.cat([self.pix_coords, self.ones], 1)

    def forward(self, depth, inv_K):
        cam_points = torch.matmul(inv_K[:, :3, :3], self.pix_coords)
        cam_points = depth.view(self.batch_size, 1, -1) * cam_points
        return torch.cat([cam_points, self.ones], 1)


class Project3D(nn.Module):  # monodepth2/layers.py
    def __init__(self, batch_size, height, width, eps=1e-7):
        super().__init__()
        self.batch_size, self.height, self.width, self.eps = batch_size, height, width, eps

    def forward(self, points, K, T):
        P = torch.matmul(K, T)[:, :3, :]
        cam_points = torch.matmul(P, points)
        pix_coords = cam_points[:, :2, :] / (cam_points[:, 2, :].unsqueeze(1) + self.eps)
        pix_coords = pix_coords.view(self.batch_size, 2, self.height, self.width)
        pix_coords = pix_coords.permute(0, 2, 3, 1)
        pix_coords[..., 0] /= self.width - 1
        pix_coords[..., 1] /= self.height - 1
        return (pix_coords - 0.5) * 2


class SSIM(nn.Module):  # monodepth2/layers.py
    def __init__(self):
        super().__init__()
        self.mu_x_pool = nn.AvgPool2d(3, 1)
        self.mu_y_pool = nn.AvgPool2d(3, 1)
        self.sig_x_pool = nn.AvgPool2d(3, 1)
        self.sig_y_pool = nn.AvgPool2d(3, 1)
        self.sig_xy_pool = nn.AvgPool2d(3, 1)
        self.refl = nn.ReflectionPad2d(1)
        self.C1 = 0.01 ** 2
        self.C2 = 0.03 ** 2

    def forward(self, x, y):
        x = self.refl(x)
        y = self.refl(y)
        mu_x = self.mu_x_pool(x)
        mu_y = self.mu_y_pool(y)
        sigma_x = self.sig_x_pool(x ** 2) - mu_x ** 2
        sigma_y = self.sig_y_pool(y ** 2) - mu_y ** 2
        sigma_xy = self.sig_xy_pool(x * y) - mu_x * mu_y
        SSIM_n = (2 * mu_x * mu_y + self.C1) * (2 * sigma_xy + self.C2)
        SSIM_d = (mu_x ** 2 + mu_y ** 2 + self.C1) * (sigma_x + sigma_y + self.C2)
        return torch.clamp((1 - SSIM_n / SSIM_d) / 2, 0, 1)


ssim = SSIM()


def compute_reprojection_loss(pred, target):  # monodepth2/trainer.py
    l1_loss = torch.abs(target - pred).mean(1, True)
    ssim_loss = ssim(pred, target).mean(1, True)
    return 0.85 * ssim_loss + 0.15 * l1_loss


def get_smooth_loss(disp, img):  # monodepth2/layers.py
    grad_disp_x = torch.abs(disp[:, :, :, :-1] - disp[:, :, :, 1:])
    grad_disp_y = torch.abs(disp[:, :, :-1, :] - disp[:, :, 1:, :])
    grad_img_x = torch.mean(torch.abs(img[:, :, :, :-1] - img[:, :, :, 1:]), 1, keepdim=True)
    grad_img_y = torch.mean(torch.abs(img[:, :, :-1, :] - img[:, :, 1:, :]), 1, keepdim=True)
    grad_disp_x *= torch.exp(-grad_img_x)
    grad_disp_y *= torch.exp(-grad_img_y)
    return grad_disp_x.mean() + grad_disp_y.mean()


def disp_to_depth(disp, min_depth, max_depth):  # monodepth2/layers.py
    min_disp, max_disp = 1 / max_depth, 1 / min_depth
    scaled_disp = min_disp + (max_disp - min_disp) * disp
    return scaled_disp, 1 / scaled_disp


# -- warps with depth and pose (frames: target, then the sources), and the loss
images, K, inv_K, T = t("images"), t("K4"), t("inv_K4"), t("T")
nb, nf, _, height, width = images.shape
backproject = BackprojectDepth(nb, height, width)
project = Project3D(nb, height, width)
target = images[:, 0]
identity = torch.cat([compute_reprojection_loss(images[:, j], target)
                      for j in range(1, nf)], 1)
total = 0
for s in (0, 1):
    disp = t(f"disp{s}")
    full = disp if s == 0 else F.interpolate(disp, [height, width], mode="bilinear",
                                             align_corners=False)
    _, depth = disp_to_depth(full, 0.1, 100.0)
    cam_points = backproject(depth, inv_K)
    reproj = []
    for j in range(1, nf):
        grid = project(cam_points, K, T[:, j - 1])
        warped = F.grid_sample(images[:, j], grid, padding_mode="border")
        if s == 0:
            out[f"warped{j}"] = warped.numpy()
        reproj.append(compute_reprojection_loss(warped, target))
    combined = torch.cat((identity, torch.cat(reproj, 1)), dim=1)   # no noise: see the test
    to_optimise, _ = torch.min(combined, dim=1)
    color = target if s == 0 else t("pyramid1")
    mean_disp = disp.mean(2, True).mean(3, True)
    smooth = get_smooth_loss(disp / (mean_disp + 1e-7), color)
    loss = to_optimise.mean() + 1e-3 * smooth / (2 ** s)
    out[f"loss{s}"] = loss.numpy()
    total = total + loss
out["loss"] = (total / 2).numpy()
np.savez(sys.argv[2], **out)
'''


def _nchw(a):
    return np.ascontiguousarray(np.moveaxis(np.asarray(a), -1, -3))


def _nhwc(a):
    return np.moveaxis(np.asarray(a), -3, -1)


def _random_pose(rng, n):
    axisangle = rng.uniform(-0.03, 0.03, (n, 3)).astype(np.float32)
    translation = rng.uniform(-0.15, 0.15, (n, 3)).astype(np.float32)
    return np.asarray(geometry.pose_to_matrix(jnp.asarray(axisangle), jnp.asarray(translation)))


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """Random inputs (numpy), and torch's outputs on them."""
    if not TORCH_PY.is_file():
        pytest.skip(f"no PyTorch interpreter at {TORCH_PY} (set JAXDEPTH_TORCH_PYTHON or run "
                    "scripts/setup.sh --test)")
    rng = np.random.default_rng(18)
    inp = {}
    inp["s_img"] = rng.uniform(0, 1, (SB, 3, SH, SW)).astype(np.float32)
    # pixel coordinates well outside the image on every side, and exact integers / edges
    xs = rng.uniform(-4.0, SW + 3.0, (SB, 9, 11))
    ys = rng.uniform(-4.0, SH + 3.0, (SB, 9, 11))
    xs[:, 0, :4] = [0.0, SW - 1.0, 5.0, -0.5]
    ys[:, 0, :4] = [0.0, SH - 1.0, 3.0, SH - 0.5]
    inp["s_coords"] = np.stack([xs, ys], -1).astype(np.float32)

    images = rng.uniform(0, 1, (B, 3, 3, H, W)).astype(np.float32)
    # smooth images, so that a sub-pixel shift of the sample is a smooth change of the loss
    yy, xx = np.mgrid[0:H, 0:W]
    for f in range(3):
        for c in range(3):
            phase = rng.uniform(0, 6.3, B)[:, None, None]
            images[:, f, c] = 0.5 + 0.4 * np.sin(0.31 * xx + 0.23 * (c + 1) * yy + phase)
    K = np.tile(np.array([[0.58 * W, 0, 0.5 * W], [0, 1.92 * H, 0.5 * H], [0, 0, 1]],
                         np.float32), (B, 1, 1))
    K4 = np.tile(np.eye(4, dtype=np.float32), (B, 1, 1))
    K4[:, :3, :3] = K
    T = np.stack([_random_pose(rng, B), _random_pose(rng, B)], axis=1)    # (B, 2, 4, 4)
    inp.update(images=images, K4=K4, inv_K4=np.linalg.inv(K4).astype(np.float32), T=T)
    inp["disp0"] = rng.uniform(0.05, 0.4, (B, 1, H, W)).astype(np.float32)
    inp["disp1"] = rng.uniform(0.05, 0.4, (B, 1, H // 2, W // 2)).astype(np.float32)
    inp["pyramid1"] = rng.uniform(0, 1, (B, 3, H // 2, W // 2)).astype(np.float32)

    tmp = tmp_path_factory.mktemp("sampling")
    np.savez(tmp / "in.npz", **inp)
    script = tmp / "torch_sampling.py"
    script.write_text(TORCH_SCRIPT)
    proc = subprocess.run([str(TORCH_PY), str(script), str(tmp / "in.npz"), str(tmp / "out.npz")],
                          capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        if "No module named 'torch'" in proc.stderr:
            pytest.skip(f"{TORCH_PY} has no torch")
        raise AssertionError(f"torch reference failed:\n{proc.stderr}")
    with np.load(tmp / "out.npz") as data:
        ref = {k: data[k] for k in data.files}
    return inp, ref


def _sample(inp, mode):
    img = jnp.asarray(_nhwc(inp["s_img"]))
    coords = geometry.SAMPLING[mode](jnp.asarray(inp["s_coords"]), SH, SW)
    return np.asarray(geometry.bilinear_sample(img, coords))


def test_torch13_mode_equals_grid_sample_default_align_corners(case):
    inp, ref = case
    got = _sample(inp, "monodepth2_torch13")
    np.testing.assert_allclose(got, _nhwc(ref["s_torch13"]), rtol=0, atol=2e-6)
    # the two conventions differ by far more than that on these coordinates
    assert np.abs(_sample(inp, "centers") - _nhwc(ref["s_torch13"])).max() > 0.05


def test_default_mode_equals_grid_sample_align_corners_true(case):
    inp, ref = case
    np.testing.assert_allclose(_sample(inp, "centers"), _nhwc(ref["s_true"]), rtol=0, atol=2e-6)


def test_torch13_warp_equals_monodepth2_project3d_grid_sample(case):
    """Depth + pose: geometry.warp in the new mode reads what Monodepth2's warp reads."""
    inp, ref = case
    images = _nhwc(inp["images"])
    _, depth = geometry.disp_to_depth(jnp.asarray(_nhwc(inp["disp0"])), 0.1, 100.0)
    K = jnp.asarray(inp["K4"][:, :3, :3])
    for j in (1, 2):
        warped, _ = geometry.warp(jnp.asarray(images[:, j]), depth, K,
                                  jnp.asarray(inp["T"][:, j - 1]),
                                  geometry.monodepth2_torch13_coords)
        # coordinates agree to float32 rounding of the projection (~1e-5 px at this size)
        np.testing.assert_allclose(np.asarray(warped), _nhwc(ref[f"warped{j}"]), rtol=0,
                                   atol=2e-5)


def test_transform_is_the_analytic_shift():
    """x' = x W / (W - 1) - 0.5 (likewise y), in float64, including far outside the image."""
    rng = np.random.default_rng(0)
    coords = rng.uniform(-50, 700, (1000, 2)).astype(np.float32)
    got = np.asarray(geometry.monodepth2_torch13_coords(jnp.asarray(coords), 192, 640))
    c = coords.astype(np.float64)
    want = np.stack([c[:, 0] * 640 / 639 - 0.5, c[:, 1] * 192 / 191 - 0.5], -1)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4)
    assert np.all(np.asarray(geometry.sample_at_centers(jnp.asarray(coords), 192, 640))
                  == coords)


def _batch(inp):
    images = _nhwc(inp["images"])
    return Batch(images=jnp.asarray(images), images_aug=jnp.asarray(images),
                 K=jnp.asarray(inp["K4"][:, :3, :3]),
                 pyramid=(jnp.asarray(_nhwc(inp["pyramid1"])),))


def _md2_loss(inp, sampling_mode):
    """jaxdepth's Monodepth2 objective, bound from a Config as training binds it."""
    cfg = replace(Config(), data=dict(frame_ids=(0, -1, 1)), model=dict(scales=(0, 1)),
                  loss=dict(sampling=sampling_mode, identity_noise=0.0))
    T = jnp.asarray(inp["T"])
    objective = md2.make_objective(cfg)
    outputs = md2.DepthPoseOutputs(
        (jnp.asarray(_nhwc(inp["disp0"])), jnp.asarray(_nhwc(inp["disp1"]))), None, None)
    loss, _ = objective(outputs, _batch(inp), jax.random.key(0),
                        pose_fn=lambda outputs, batch, frame_ids: T)
    return float(loss)


def test_monodepth2_loss_in_torch13_mode_equals_torch(case):
    """Monodepth2's loss (scales 0 and 1, automask, no tie-breaking noise: with zero noise
    a tie gives the same minimum either way) in the new mode equals its torch value."""
    inp, ref = case
    got = _md2_loss(inp, "monodepth2_torch13")
    np.testing.assert_allclose(got, float(ref["loss"]), rtol=2e-6)
    # the default mode's loss is measurably different from Monodepth2-on-torch>=1.3's
    assert abs(_md2_loss(inp, "centers") - float(ref["loss"])) > 50 * 2e-6 * float(ref["loss"])


def test_every_photometric_objective_binds_the_mode():
    """The objectives built on Monodepth2's loss settings take --sampling; ManyDepth refuses
    the compatibility mode (its reference samples with align_corners=True)."""
    from jaxdepth.objectives import discrete, manydepth, photometric_uncertainty, planes, vdn

    cfg = replace(Config(), loss=dict(sampling="monodepth2_torch13"))
    for module in (md2, vdn, planes, photometric_uncertainty, discrete):
        objective = module.make_objective(cfg)
        assert objective.keywords["sampling"] is geometry.monodepth2_torch13_coords, module
        inspect.signature(objective)   # raises if the loss does not take the keyword
    assert md2.make_objective(Config()).keywords["sampling"] is geometry.sample_at_centers
    with pytest.raises(ValueError, match="sampling"):
        manydepth.make_objective(cfg)
    inspect.signature(manydepth.make_objective(Config()))
    assert tuple(geometry.SAMPLING) == cfg_lib.SAMPLING_MODES


def test_config_validation():
    ok = replace(Config(), loss=dict(sampling="monodepth2_torch13"))
    assert cfg_lib.validate(ok) is ok
    with pytest.raises(ConfigError, match="--sampling=bilinear: unknown"):
        cfg_lib.validate(replace(Config(), loss=dict(sampling="bilinear")))
    with pytest.raises(ConfigError, match="--method=manydepth"):
        cfg_lib.validate(replace(Config(), loss=dict(sampling="monodepth2_torch13",
                                                     method="manydepth")))


def test_cli_refuses_an_unknown_mode_in_one_line(tmp_path):
    """bin/train.py --sampling=... with a bad value: one line naming the flag, exit 2."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, str(REPO / "bin" / "train.py"),
                           "--flagfile", str(REPO / "configs" / "synthetic.flags"),
                           "--sampling=torch13", "--run_dir", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "--sampling=torch13" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
