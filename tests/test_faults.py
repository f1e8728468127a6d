"""Fault injection through the command lines: every bad input is one line on stderr naming the
file, split line or flag, exit status 2, no traceback (only with --verbose), and nothing is
lost or written partially.

The inputs are real files in the real formats (KITTI-syntax fixtures from kitti_fixtures, the
synthetic generator's layout, .npz / .pth weights); every failure path stops before a train
step is compiled, so the whole file takes seconds per case.
"""
from __future__ import annotations

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

import kitti_fixtures as kf
from training_fixtures import REPO, subprocess_env

PY = sys.executable
W, H = 64, 32                      # fixture images; --height 32 --width 64 is a valid size


def run(args, **kw):
    return subprocess.run([PY] + [str(a) for a in args], capture_output=True, text=True,
                          cwd=REPO, env=subprocess_env(), timeout=300, **kw)


def assert_one_line(res, script, *needles):
    """Exit status 2, a single stderr line `<script>: ...` holding every needle, no traceback."""
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, (res.returncode, res.stderr[-3000:])
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"{script}: "), lines[0]
    for needle in needles:
        assert str(needle) in lines[0], (needle, lines[0])
    return lines[0]


def tree(path):
    """{relative path: bytes} of every file under `path` (to show nothing changed)."""
    out = {}
    for folder, _, files in os.walk(path):
        for name in files:
            p = os.path.join(folder, name)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, path)] = fh.read()
    return out


@pytest.fixture
def drive(tmp_path):
    """A 7-frame KITTI raw drive (64x32, velodyne scans) and a 3-line training split."""
    root = tmp_path / "kitti"
    kf.write_raw_drive(str(root), n_frames=7, width=W, height=H, velodyne=True)
    split = tmp_path / "train_files.txt"
    split.write_text("".join(f"{kf.DRIVE} {i} l\n" for i in (1, 2, 3)))
    return root, split


def frame_path(root, i, cam=2):
    return os.path.join(root, kf.DRIVE, f"image_0{cam}", "data", f"{i:010d}.png")


def train_args(root, split, run_dir, *extra):
    return ["bin/train.py", "--dataset=kitti", f"--data_path={root}",
            f"--train_split_file={split}", "--img_ext=.png", f"--height={H}", f"--width={W}",
            "--batch_size=2", "--num_threads=1", f"--run_dir={run_dir}", "--val_every=0",
            "--progress=false", *extra]


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder nobody may write into (a read-only bind mount when running as root, who
    ignores permission bits)."""
    d = tmp_path / "read_only"
    d.mkdir()
    mounted = False
    if os.geteuid() == 0:
        ok = subprocess.run(["mount", "--bind", str(d), str(d)], capture_output=True)
        if ok.returncode == 0:
            mounted = True
            ok = subprocess.run(["mount", "-o", "remount,ro,bind", str(d)], capture_output=True)
        if ok.returncode != 0:
            if mounted:
                subprocess.run(["umount", str(d)])
            pytest.skip("root without mount rights: no read-only folder to test with")
    else:
        d.chmod(0o555)
    try:
        open(d / "probe", "w").close()
        pytest.skip("could not make a read-only folder")
    except OSError:
        pass
    yield d
    if mounted:
        subprocess.run(["umount", str(d)])
    else:
        d.chmod(0o755)


# ----------------------------------------------------------------------------- 3: frame sizes

def test_neighbour_of_wrong_size_names_file_and_split_line(drive, tmp_path):
    root, split = drive
    kf.write_image(frame_path(root, 2), kf.frame_image(2, 48, 24))   # frame 2: 48x24, not 64x32
    res = run(train_args(root, split, tmp_path / "run"))
    line = assert_one_line(res, "train.py", frame_path(root, 2), "48x24", "expected 64x32")
    # the sample that needs frame 2 is line 1 (its +1), 2 (target) or 3 (its -1)
    assert any(f"{split}:{n}:" in line for n in (1, 2, 3)), line

    # --skip_bad_samples skips and counts them: lines 1-3 need frame 2, lines 4-5 do not
    from jaxdepth.data.kitti import KITTIRawDataset

    split.write_text("".join(f"{kf.DRIVE} {i} l\n" for i in (1, 2, 3, 4, 5)))
    ds = KITTIRawDataset(str(root), split_file=str(split), height=H, width=W, img_ext=".png",
                         skip_bad_samples=True)
    sample = ds.load(0)
    assert sample.name == f"{kf.DRIVE} 4 l" and ds.num_bad_samples == 3
    assert ds.bad_sample_report().count(frame_path(root, 2)) == 3


def test_target_of_wrong_size_is_blamed_on_the_image(drive, tmp_path):
    root, split = drive
    split.write_text(f"{kf.DRIVE} 2 l\n{kf.DRIVE} 2 l\n")
    kf.write_image(frame_path(root, 2), kf.frame_image(2, 48, 24))
    res = run(train_args(root, split, tmp_path / "run"))
    assert_one_line(res, "train.py", f"{split}:", frame_path(root, 2), "target frame is 48x24",
                    "S_rect_02")


# ----------------------------------------------------------------------------- 4: NaN, scans

@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_non_finite_calibration_is_refused_by_train_and_export(drive, tmp_path, bad):
    root, split = drive
    calib = os.path.join(root, kf.DATE, "calib_cam_to_cam.txt")
    lines = open(calib).read().splitlines()
    number = next(i for i, ln in enumerate(lines, 1) if ln.startswith("P_rect_02:"))
    values = lines[number - 1].split()
    values[1] = bad                                    # fx of camera 2
    lines[number - 1] = " ".join(values)
    open(calib, "w").write("\n".join(lines) + "\n")
    res = run(train_args(root, split, tmp_path / "run"))
    assert_one_line(res, "train.py", f"{calib}:{number}", "'P_rect_02'", "non-finite")
    out = tmp_path / "gt.npz"
    res = run(["bin/export_gt_depth.py", f"--data_path={root}", f"--split_file={split}",
               f"--output={out}"])
    assert_one_line(res, "export_gt_depth.py", f"{calib}:{number}", "'P_rect_02'")
    assert not out.exists()


def test_non_finite_oxts_is_refused(drive, tmp_path):
    root, split = drive
    oxts = os.path.join(root, kf.DRIVE, "oxts", "data", f"{2:010d}.txt")
    values = open(oxts).read().split()
    values[8] = "nan"                                  # vf, the speed of the velocity term
    open(oxts, "w").write(" ".join(values) + "\n")
    res = run(train_args(root, split, tmp_path / "run", "--velocity_weight=0.1"))
    assert_one_line(res, "train.py", f"{oxts}:1", "'vf'", f"{split}:")


def scan_path(root, i):
    return os.path.join(root, kf.DRIVE, "velodyne_points", "data", f"{i:010d}.bin")


@pytest.mark.parametrize("case", ["empty", "behind"])
def test_pointless_velodyne_scan_is_refused_by_export(drive, tmp_path, case):
    root, split = drive
    if case == "empty":
        open(scan_path(root, 2), "wb").close()
        needle = "no point"
    else:       # 50 points, all behind the scanner (x < 0): none lands in the image
        pts = np.tile(np.array([[-5.0, 0.0, 0.0, 0.5]], np.float32), (50, 1))
        pts.tofile(scan_path(root, 2))
        needle = "none of the 50 points"
    out = tmp_path / "gt.npz"
    res = run(["bin/export_gt_depth.py", f"--data_path={root}", f"--split_file={split}",
               f"--output={out}"])
    assert_one_line(res, "export_gt_depth.py", f"{split}:2", scan_path(root, 2), needle)
    assert not out.exists() and not list(tmp_path.glob("gt.npz*"))


def test_ground_truth_map_without_valid_pixel_names_file_and_line(drive, tmp_path):
    root, split = drive
    from jaxdepth.data import gt_export
    from jaxdepth.data.errors import DataError
    from jaxdepth.evaluation.depth import ground_truth

    maps = [np.full((H, W), 5.0, np.float32) for _ in range(3)]
    maps[1][:] = 0.0                                   # the map of split line 2: nothing valid
    gt_file = tmp_path / "gt_depths.npz"
    gt_export.save_gt_depths(gt_file, maps)
    with pytest.raises(DataError) as err:
        ground_truth(str(root), str(split), gt_file=str(gt_file))
    assert str(gt_file) in str(err.value) and f"{split}:2" in str(err.value)


# ----------------------------------------------------------------------------- 7: every CLI

def test_verbose_shows_the_traceback(drive, tmp_path):
    root, split = drive
    kf.write_image(frame_path(root, 2), kf.frame_image(2, 48, 24))
    res = run(train_args(root, split, tmp_path / "run", "--verbose"))
    assert res.returncode != 0 and "Traceback" in res.stderr and "ImageError" in res.stderr


def test_bad_flags_are_one_line(tmp_path):
    res = run(["bin/train.py", "--batchsize=3"])
    assert_one_line(res, "train.py", "batchsize")
    res = run(["bin/export_gt_depth.py", f"--output={tmp_path / 'x.npz'}"])   # no --data_path
    assert_one_line(res, "export_gt_depth.py", "data_path")


def test_empty_split_file_is_named(drive, tmp_path):
    root, _ = drive
    empty = tmp_path / "empty.txt"
    empty.write_text("")
    res = run(train_args(root, empty, tmp_path / "run"))
    assert_one_line(res, "train.py", f"--train_split_file={empty}", "empty")
    comments = tmp_path / "comments.txt"
    comments.write_text("# nothing here\n\n")
    res = run(train_args(root, comments, tmp_path / "run"))
    assert_one_line(res, "train.py", str(comments), "no sample line")
    res = run(["bin/export_gt_depth.py", f"--data_path={root}", f"--split_file={empty}",
               f"--output={tmp_path / 'gt.npz'}"])
    assert_one_line(res, "export_gt_depth.py", str(empty), "no sample line")
    assert not (tmp_path / "gt.npz").exists()


def test_read_only_output_folders(drive, read_only_dir, tmp_path):
    root, split = drive
    res = run(train_args(root, split, read_only_dir / "run"))
    assert_one_line(res, "train.py", f"--run_dir={read_only_dir / 'run'}", "cannot write")
    res = run(["bin/export_gt_depth.py", f"--data_path={root}", f"--split_file={split}",
               f"--output={read_only_dir / 'gt.npz'}"])
    assert_one_line(res, "export_gt_depth.py", f"--output={read_only_dir / 'gt.npz'}")
    # evaluate.py checks its --output before loading anything (this checkpoint folder is empty)
    (tmp_path / "empty_run").mkdir()
    res = run(["bin/evaluate.py", f"--checkpoint={tmp_path / 'empty_run'}", f"--data_path={root}",
               f"--split_file={split}", f"--output={read_only_dir / 'res.json'}"])
    assert_one_line(res, "evaluate.py", f"--output={read_only_dir / 'res.json'}")
    assert os.listdir(read_only_dir) == []


def test_convert_weights_refuses_garbage_truncated_and_pickled_files(tmp_path):
    marker = tmp_path / "code_ran"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    good = tmp_path / "good.npz"
    np.savez(good, **{"conv1.weight": np.zeros((64, 3, 7, 7), np.float32)})
    files = {"garbage.npz": os.urandom(4096), "truncated.npz": good.read_bytes()[:300]}
    evil = np.empty(1, object)
    evil[0] = Payload()
    with open(tmp_path / "pickled.npz", "wb") as fh:
        np.savez(fh, **{"conv1.weight": evil})
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "pickled.pth").write_bytes(pickle.dumps({"conv1.weight": Payload()}))
    for name in ("garbage.npz", "truncated.npz", "pickled.npz", "pickled.pth"):
        out = tmp_path / f"out_{name}.npz"
        res = run(["bin/convert_weights.py", f"--input={tmp_path / name}", f"--output={out}"])
        assert_one_line(res, "convert_weights.py", tmp_path / name)
        assert not out.exists() and not marker.exists()


def test_make_synthetic_never_mixes_datasets(drive, tmp_path):
    root, _ = drive
    before = tree(root)
    args = ["bin/make_synthetic.py", "--num_sequences=3", "--frames=3", "--width=64",
            "--height=32", "--progress=false"]
    res = run(args + [f"--out={root}"])            # a folder holding a KITTI tree: refused
    assert_one_line(res, "make_synthetic.py", root, "not a jaxdepth synthetic dataset")
    assert tree(root) == before

    out = tmp_path / "syn"
    assert run(args + [f"--out={out}", "--frames=4"]).returncode == 0
    first = tree(out)
    res = run(args + [f"--out={out}"])              # other settings: refused, nothing changed
    assert_one_line(res, "make_synthetic.py", out, "--overwrite")
    assert tree(out) == first
    res = run(args + [f"--out={out}", "--overwrite"])
    assert res.returncode == 0, res.stderr[-2000:]
    frames = [p for p in tree(out) if "/image_02/data/" in p]
    assert len(frames) == 3 * 3                     # no frame 3 left from the 4-frame dataset
    assert "generating 3 sequences x 3 frames (9 frames) at 64x32, about" in res.stdout


def test_synthetic_training_data_announces_what_it_generates(tmp_path):
    data = tmp_path / "generated"
    res = run(["bin/train.py", "--dataset=synthetic", f"--data_path={data}", "--img_ext=.png",
               f"--height={H}", f"--width={W}", "--synthetic_sequences=3", "--synthetic_frames=3",
               f"--synthetic_width={W}", f"--synthetic_height={H}", "--batch_size=4",
               f"--run_dir={tmp_path / 'run'}", "--progress=false", "--val_every=0"])
    # one train line (3 frames, both neighbours needed) < batch 4: stops after the generation
    assert_one_line(res, "train.py", "--batch_size=4")
    first = res.stdout.splitlines()[0]
    assert first.startswith(f"--data_path={data} does not hold the synthetic driving data: "
                            "generating 3 sequences x 3 frames (9 frames) at 64x32, about ")
    assert (data / "splits" / "train_files.txt").is_file()


# ----------------------------------------------------------------------------- 8: files first

def test_files_named_by_flags_are_checked_before_any_work(drive, tmp_path):
    root, split = drive
    run_dir = tmp_path / "run"
    cases = [(["--weights_init=" + str(tmp_path / "resnet18.npz")], "--weights_init="),
             ([f"--val_split_file={tmp_path / 'val.txt'}"], "--val_split_file="),
             (["--method=self_teaching", f"--teacher_checkpoint={tmp_path / 'teacher'}"],
              "--teacher_checkpoint=")]
    for extra, flag in cases:
        res = run(train_args(root, split, run_dir, *extra))
        assert_one_line(res, "train.py", flag, "no such")
        assert not run_dir.exists()                 # nothing built, nothing written
    res = run(train_args(tmp_path / "nodata", split, run_dir))
    assert_one_line(res, "train.py", f"--data_path={tmp_path / 'nodata'}", "no such directory")
    res = run(train_args(root, tmp_path / "missing.txt", run_dir))
    assert_one_line(res, "train.py", "--train_split_file=", "no such file")
    assert not run_dir.exists()
