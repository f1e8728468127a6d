"""Monodepth2's evaluation path through bin/evaluate.py and bin/infer.py, as a Monodepth2 user
drives them: a weights folder saved by PyTorch, Monodepth2's flags, external disparities,
Monodepth2-format ground truth (never unpickled), on the tiny synthetic KITTI-layout data.

The torch side runs under the PyTorch interpreter (tests/torch_reference.py's modules, as in
tests/test_convert.py) and those tests skip without it; the reference metrics are Monodepth2's
evaluate_depth.py arithmetic re-done here in numpy.
"""
from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import cv2
import numpy as np
import pytest

from training_fixtures import REPO, make_dataset, subprocess_env

PY = sys.executable
TORCH_PY = pathlib.Path(os.environ.get("JAXDEPTH_TORCH_PYTHON",
                                       REPO / ".venv-torch" / "bin" / "python"))

# Run by the torch interpreter: random-weight Monodepth2 encoder / depth decoder saved as
# Monodepth2 does (encoder.pth with height / width / use_stereo), their scaled disparities on
# the given images (disp_to_depth with 0.1 .. 100 m), and Monodepth2's post-processing.
TORCH_SCRIPT = r'''
import os, sys
import numpy as np
import torch
sys.path.insert(0, sys.argv[1])
from torch_reference import BasicBlock, DepthDecoder, ResNet, _randomise_bn

out, images = sys.argv[2], np.load(sys.argv[3])
torch.manual_seed(0)
torch.set_num_threads(1)


class ResnetEncoder(torch.nn.Module):   # Monodepth2's wrapper: keys 'encoder.*'
    def __init__(self):
        super().__init__()
        self.encoder = ResNet(BasicBlock, (2, 2, 2, 2))

    def forward(self, x):
        return self.encoder(x)


enc, dec = ResnetEncoder(), DepthDecoder()
_randomise_bn(enc, torch.Generator().manual_seed(1))
enc.eval()
dec.eval()
sd = enc.state_dict()
sd["height"], sd["width"], sd["use_stereo"] = int(images.shape[1]), int(images.shape[2]), False
for folder in ("pth", "npz"):
    os.makedirs(os.path.join(out, folder), exist_ok=True)
torch.save(sd, os.path.join(out, "pth", "encoder.pth"))
torch.save(dec.state_dict(), os.path.join(out, "pth", "depth.pth"))
for name in ("encoder", "depth"):   # the .npz route of a machine without torch
    loaded = torch.load(os.path.join(out, "pth", name + ".pth"), weights_only=True)
    np.savez(os.path.join(out, "npz", name + ".npz"),
             **{k: np.asarray(v) for k, v in loaded.items()})


def scaled_disp(x):
    with torch.no_grad():
        sig = dec(enc(x))[0][:, 0].numpy()
    return 1 / 100.0 + (1 / 0.1 - 1 / 100.0) * sig


x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0
d = scaled_disp(x)
df = scaled_disp(torch.flip(x, [3]))[:, :, ::-1]
_, h, w = d.shape                           # Monodepth2's batch_post_process_disparity
m = 0.5 * (d + df)
l, _ = np.meshgrid(np.linspace(0, 1, w), np.linspace(0, 1, h))
l_mask = (1.0 - np.clip(20 * (l - 0.05), 0, 1))[None, ...]
r_mask = l_mask[:, :, ::-1]
np.save(os.path.join(out, "disps.npy"), d.astype(np.float32))
np.save(os.path.join(out, "disps_pp.npy"),
        (r_mask * d + l_mask * df + (1.0 - l_mask - r_mask) * m).astype(np.float32))
'''


def run(args, timeout=300):
    return subprocess.run([PY] + [str(a) for a in args], capture_output=True, text=True,
                          cwd=REPO, env=subprocess_env(), timeout=timeout)


def evaluate(*args):
    return run(["bin/evaluate.py", *args])


def one_line_error(res, *needles):
    """Exit status 2, one line on stderr, no traceback, naming each needle."""
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr[-2000:]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr[-2000:]
    for needle in needles:
        assert str(needle) in lines[0], lines[0]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = make_dataset(tmp_path_factory.mktemp("md2_eval_data"))
    split = root / "splits" / "test_files.txt"
    lines = [ln.split() for ln in split.read_text().splitlines() if ln.strip()]
    images = np.stack([cv2.imread(str(root / f / "image_02" / "data" / f"{int(i):010d}.png"))
                       [..., ::-1] for f, i, _ in lines])
    gt_file = root / "gt_exported.npz"
    res = run(["bin/export_gt_depth.py", f"--data_path={root}", f"--split_file={split}",
               f"--output={gt_file}"])
    assert res.returncode == 0, res.stderr[-2000:]
    # The test's own trusted file, read the plain numpy way.
    gts = list(np.load(gt_file, allow_pickle=True)["data"])
    return {"root": root, "split": split, "images": images, "gts": gts}


@pytest.fixture(scope="module")
def md2(data, tmp_path_factory):
    if not TORCH_PY.is_file():
        pytest.skip(f"no PyTorch interpreter at {TORCH_PY} (set JAXDEPTH_TORCH_PYTHON)")
    out = tmp_path_factory.mktemp("md2_weights")
    np.save(out / "images.npy", data["images"])
    (out / "make.py").write_text(TORCH_SCRIPT)
    proc = subprocess.run([str(TORCH_PY), str(out / "make.py"), str(REPO / "tests"), str(out),
                           str(out / "images.npy")], capture_output=True, text=True, timeout=300)
    if proc.returncode != 0 and "No module named 'torch'" in proc.stderr:
        pytest.skip(f"{TORCH_PY} has no torch")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


# ------------------------------------------------------------------ Monodepth2's arithmetic

def md2_errors(gt, pred):
    """Monodepth2's compute_errors."""
    thresh = np.maximum(gt / pred, pred / gt)
    a1, a2, a3 = [(thresh < 1.25 ** k).mean() for k in (1, 2, 3)]
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    return dict(abs_rel=abs_rel, sq_rel=sq_rel, rmse=rmse, rmse_log=rmse_log, a1=a1, a2=a2,
                a3=a3)


def md2_evaluate(gts, disps, eigen_crop, median, factor):
    """Monodepth2's evaluate_depth.py loop over (already scaled) disparities."""
    errors = []
    for gt, disp in zip(gts, disps):
        h, w = gt.shape
        pred = 1 / cv2.resize(disp, (w, h))
        if eigen_crop:
            mask = (gt > 1e-3) & (gt < 80)
            crop = np.array([0.40810811 * h, 0.99189189 * h, 0.03594771 * w,
                             0.96405229 * w]).astype(np.int32)
            crop_mask = np.zeros(mask.shape)
            crop_mask[crop[0]:crop[1], crop[2]:crop[3]] = 1
            mask = mask & (crop_mask > 0)
        else:
            mask = gt > 0
        pred, g = pred[mask] * factor, gt[mask]
        if median:
            pred *= np.median(g) / np.median(pred)
        errors.append(md2_errors(g, np.clip(pred, 1e-3, 80)))
    return {k: float(np.mean([e[k] for e in errors])) for k in errors[0]}


def assert_rows_close(row, want, rtol=1e-5):
    for k, v in want.items():
        assert row[k] == pytest.approx(v, rel=rtol, abs=1e-7), (k, row[k], v)


# ------------------------------------------------------------------------------- the tests

def test_post_process_is_monodepth2_ramp_blend():
    from jaxdepth.evaluation.predict import post_process_disparity

    rng = np.random.default_rng(0)
    d, df = rng.random((3, 5, 60)), rng.random((3, 5, 60))
    _, h, w = d.shape
    l, _ = np.meshgrid(np.linspace(0, 1, w), np.linspace(0, 1, h))
    l_mask = (1.0 - np.clip(20 * (l - 0.05), 0, 1))[None]
    r_mask = l_mask[:, :, ::-1]
    want = r_mask * d + l_mask * df + (1.0 - l_mask - r_mask) * 0.5 * (d + df)
    got = post_process_disparity(d, df)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # left edge from the flipped prediction, right edge from the original, mean in the middle
    np.testing.assert_allclose(got[..., 0], df[..., 0])
    np.testing.assert_allclose(got[..., -1], d[..., -1])
    np.testing.assert_allclose(got[..., w // 2], 0.5 * (d + df)[..., w // 2])


def test_monodepth2_folder_evaluates_to_torch_disparities(data, md2, tmp_path):
    common = [f"--data_path={data['root']}", f"--split_file={data['split']}", "--eval_mono"]
    res = evaluate(f"--load_weights_folder={md2 / 'npz'}", *common, "--save_pred_disps",
                   f"--eval_out_dir={tmp_path / 'a'}", f"--output={tmp_path / 'model.json'}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"evaluated: Monodepth2 weights {md2 / 'npz'} (encoder.npz, depth.npz)" in res.stdout
    saved = np.load(tmp_path / "a" / "disps_test_files_split.npy")
    want = np.load(md2 / "disps.npy")
    assert saved.shape == want.shape == (len(data["gts"]), 64, 192)
    np.testing.assert_allclose(saved, want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    model_rows = json.loads((tmp_path / "model.json").read_text())
    assert_rows_close(model_rows["model (median scaling)"],
                      md2_evaluate(data["gts"], want, True, True, 1.0), rtol=1e-4)

    # the same disparities from the file: the same table
    res = evaluate(f"--ext_disp_to_eval={md2 / 'disps.npy'}", *common,
                   f"--output={tmp_path / 'ext.json'}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"evaluated: disparities {md2 / 'disps.npy'} (8, 64, 192)" in res.stdout
    ext = json.loads((tmp_path / "ext.json").read_text())["ext_disp (median scaling)"]
    assert_rows_close(ext, model_rows["model (median scaling)"], rtol=1e-4)

    # .pth folder: read through torch where this interpreter has it, else one clear line
    res = evaluate(f"--load_weights_folder={md2 / 'pth'}", *common, "--save_pred_disps")
    try:
        import torch  # noqa: F401
        assert res.returncode == 0, res.stderr[-3000:]
        np.testing.assert_allclose(np.load(md2 / "pth" / "disps_test_files_split.npy"), want,
                                   rtol=1e-5, atol=1e-5 * np.abs(want).max())
    except ImportError:
        one_line_error(res, "encoder.pth", "PyTorch")


def test_test_zoom_scores_zoomed_images_on_the_ground_truth_window(data, md2, tmp_path):
    res = evaluate(f"--load_weights_folder={md2 / 'npz'}", f"--data_path={data['root']}",
                   f"--split_file={data['split']}", "--eval_mono", "--test_zoom=0.5",
                   "--save_pred_disps", f"--eval_out_dir={tmp_path}",
                   f"--output={tmp_path / 'zoom.json'}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "images zoomed: the centre 0.5 of each axis" in res.stdout
    disps = np.load(tmp_path / "disps_test_files_split.npy")
    unzoomed = np.load(md2 / "disps.npy")
    assert disps.shape == unzoomed.shape and not np.allclose(disps, unzoomed, rtol=0.05)
    # Written out here: Garg's mask on the whole map, then its centre half on each axis
    # (the 64x192 input's window is rows 16..48, columns 48..144).
    errors = []
    for gt, disp in zip(data["gts"], disps):
        h, w = gt.shape
        top, bottom, left, right = (np.array([0.40810811 * h, 0.99189189 * h,
                                              0.03594771 * w, 0.96405229 * w]).astype(int))
        garg = np.zeros(gt.shape, bool)
        garg[top:bottom, left:right] = True
        win = (slice(h // 4, 3 * h // 4), slice(w // 4, 3 * w // 4))
        g, inside = gt[win], garg[win]
        pred = 1 / cv2.resize(disp, (g.shape[1], g.shape[0]))
        mask = inside & (g > 1e-3) & (g < 80)
        p, g = pred[mask], g[mask]
        p = p * np.median(g) / np.median(p)
        errors.append(md2_errors(g, np.clip(p, 1e-3, 80)))
    want = {k: float(np.mean([e[k] for e in errors])) for k in errors[0]}
    rows = json.loads((tmp_path / "zoom.json").read_text())
    assert_rows_close(rows["model (median scaling)"], want, rtol=1e-4)


def test_post_process_stereo_and_inference_match_torch(data, md2, tmp_path):
    # bin/convert_weights.py's conversion of the folder is accepted as well
    conv = tmp_path / "converted"
    res = run(["bin/convert_weights.py", f"--input={md2 / 'npz'}", f"--output={conv}"])
    assert res.returncode == 0, res.stderr[-2000:]
    res = evaluate(f"--load_weights_folder={conv}", f"--data_path={data['root']}",
                   f"--split_file={data['split']}", "--eval_stereo", "--post_process",
                   "--save_pred_disps", f"--output={tmp_path / 'pp.json'}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "model flip post-processed" in res.stdout and "depth x 5.4" in res.stdout
    want = np.load(md2 / "disps_pp.npy")
    np.testing.assert_allclose(np.load(conv / "disps_test_files_split.npy"), want,
                               rtol=1e-5, atol=1e-5 * np.abs(want).max())
    rows = json.loads((tmp_path / "pp.json").read_text())
    assert list(rows) == ["model (none scaling)"]
    assert_rows_close(rows["model (none scaling)"],
                      md2_evaluate(data["gts"], want, True, False, 5.4), rtol=1e-4)

    # inference on the same weights: depth = 1 / the torch disparity
    img = tmp_path / "img"
    img.mkdir()
    cv2.imwrite(str(img / "f3.png"), data["images"][3][..., ::-1])
    res = run(["bin/infer.py", img, f"--checkpoint={md2 / 'npz'}", "--output_dir",
               tmp_path / "out"])
    assert res.returncode == 0, res.stderr[-3000:]
    depth = np.load(tmp_path / "out" / "f3_depth.npy")
    np.testing.assert_allclose(depth, 1.0 / np.load(md2 / "disps.npy")[3], rtol=1e-4)


def test_monodepth2_gt_depths_load_without_unpickling(data, tmp_path):
    """Monodepth2's object-array gt_depths.npz gives the metrics of the computed ground truth;
    a crafted one is refused in one line and runs nothing."""
    gts = data["gts"]
    rng = np.random.default_rng(1)
    disps = (0.05 + rng.random((len(gts), 64, 192))).astype(np.float32)
    np.save(tmp_path / "disps.npy", disps)
    obj = np.empty(len(gts), dtype=object)        # Monodepth2's layout: maps in an object array
    for i, g in enumerate(gts):
        obj[i] = g.astype(np.float32)
    np.savez_compressed(tmp_path / "md2_gt.npz", data=obj)
    np.savez_compressed(tmp_path / "plain_gt.npz", data=np.stack(gts).astype(np.float32))
    common = [f"--ext_disp_to_eval={tmp_path / 'disps.npy'}", f"--data_path={data['root']}",
              f"--split_file={data['split']}", "--scaling=both"]
    rows = {}
    for name, extra in (("computed", []), ("md2", [f"--gt_depths={tmp_path / 'md2_gt.npz'}"])):
        res = evaluate(*common, *extra, f"--output={tmp_path / (name + '.json')}")
        assert res.returncode == 0, res.stderr[-3000:]
        rows[name] = json.loads((tmp_path / (name + ".json")).read_text())
    assert rows["md2"] == rows["computed"]
    from jaxdepth.data.gt_export import load_gt_depths

    for layout in ("md2_gt.npz", "plain_gt.npz"):     # (N,) object and (N, H, W) float
        loaded = load_gt_depths(tmp_path / layout)
        assert len(loaded) == len(gts)
        assert all(np.array_equal(a, b) for a, b in zip(loaded, gts))
    assert_rows_close(rows["md2"]["ext_disp (median scaling)"],
                      md2_evaluate(gts, disps, True, True, 1.0), rtol=1e-4)

    class Payload:
        def __init__(self, marker):
            self.marker = marker

        def __reduce__(self):
            return (exec, (f"open({str(self.marker)!r}, 'w').close()",))

    marker, proof = tmp_path / "ran_code", tmp_path / "would_have_run"
    evil = np.empty(2, dtype=object)
    evil[0], evil[1] = gts[0], Payload(marker)
    np.savez_compressed(tmp_path / "evil.npz", data=evil)
    res = evaluate(*common, f"--gt_depths={tmp_path / 'evil.npz'}")
    one_line_error(res, "evil.npz", "builtins.exec")
    assert not marker.exists()
    # the file is really dangerous: numpy's pickle loading runs it
    evil[1] = Payload(proof)
    np.savez_compressed(tmp_path / "evil2.npz", data=evil)
    subprocess.run([PY, "-c", "import numpy, sys; numpy.load(sys.argv[1], allow_pickle=True)"
                    "['data']", str(tmp_path / "evil2.npz")], capture_output=True, timeout=60)
    assert proof.exists()


def test_eigen_to_benchmark_selects_the_benchmark_lines(tmp_path):
    """--eval_split eigen_benchmark --eval_eigen_to_benchmark on 697 eigen disparities scores
    the 652 maps Monodepth2's id file picks (no images needed with --gt_depths)."""
    ids = np.load(REPO / "splits" / "benchmark" / "eigen_to_benchmark_ids.npy")
    rng = np.random.default_rng(2)
    disps = (0.05 + rng.random((697, 8, 24))).astype(np.float32)
    gts = [np.where(rng.random((16, 48)) < 0.3, 1 + 70 * rng.random((16, 48)), 0)
           .astype(np.float32) for _ in range(652)]
    obj = np.empty(652, dtype=object)
    for i, g in enumerate(gts):
        obj[i] = g
    np.savez_compressed(tmp_path / "gt.npz", data=obj)
    np.save(tmp_path / "eigen.npy", disps)
    common = ["--eval_split=eigen_benchmark", f"--gt_depths={tmp_path / 'gt.npz'}",
              f"--ext_disp_to_eval={tmp_path / 'eigen.npy'}", "--eval_mono"]
    res = evaluate(*common, "--eval_eigen_to_benchmark", f"--output={tmp_path / 'r.json'}")
    assert res.returncode == 0, res.stderr[-3000:]
    row = json.loads((tmp_path / "r.json").read_text())["ext_disp (median scaling)"]
    assert row["num_images"] == 652
    assert_rows_close(row, md2_evaluate(gts, disps[ids], False, True, 1.0), rtol=1e-4)
    one_line_error(evaluate(*common), "697", "652", "--eval_eigen_to_benchmark")


@pytest.mark.parametrize("args, needles", [
    (["--eval_split=odom_9"], ["--eval_split=odom_9", "bin/evaluate_pose.py"]),
    (["--eval_stereo", "--pred_depth_scale_factor=2"], ["--eval_stereo", "5.4"]),
    (["--eval_mono", "--eval_stereo"], ["--eval_mono", "--eval_stereo"]),
    (["--disable_median_scaling", "--scaling=median"], ["--disable_median_scaling"]),
    (["--models_to_load=encoder,bogus"], ["--models_to_load", "bogus"]),
    (["--checkpoint=/a", "--load_weights_folder=/b"], ["--load_weights_folder", "--checkpoint"]),
])
def test_conflicting_monodepth2_flags_stop_with_one_line(args, needles, tmp_path):
    res = evaluate(f"--ext_disp_to_eval={tmp_path / 'x.npy'}", "--split=eigen", *args)
    one_line_error(res, *needles)


def test_eigen_to_benchmark_needs_the_file_and_no_model_gives_one_line():
    one_line_error(evaluate("--load_weights_folder=/nowhere", "--eval_eigen_to_benchmark",
                            "--data_path=."), "--eval_eigen_to_benchmark", "--ext_disp_to_eval")
    one_line_error(evaluate("--split=eigen"), "--load_weights_folder", "--ext_disp_to_eval")


def test_benchmark_split_writes_monodepth2_benchmark_pngs(tmp_path):
    """--eval_split benchmark scores nothing (no public ground truth) and writes, as
    Monodepth2, uint16 PNGs of 256 * clip(5.4 / disparity at 1216x352, 0, 80)."""
    rng = np.random.default_rng(3)
    disps = (0.02 + rng.random((3, 8, 24))).astype(np.float32)
    np.save(tmp_path / "d.npy", disps)
    res = evaluate("--eval_split=benchmark", f"--ext_disp_to_eval={tmp_path / 'd.npy'}",
                   f"--eval_out_dir={tmp_path / 'out'}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "nothing is scored" in res.stdout
    pngs = sorted((tmp_path / "out" / "benchmark_predictions").iterdir())
    assert [p.name for p in pngs] == [f"{i:010d}.png" for i in range(3)]
    for p, d in zip(pngs, disps):
        want = np.uint16(np.clip(5.4 / cv2.resize(d, (1216, 352)), 0, 80) * 256)
        np.testing.assert_array_equal(cv2.imread(str(p), cv2.IMREAD_UNCHANGED), want)
