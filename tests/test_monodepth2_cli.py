"""Monodepth2's splits and training command lines, driven as a user drives bin/train.py:
the shipped split files (byte for byte, every line parsed), every `--split` name Monodepth2
knows, the KITTI flagfiles' splits, Monodepth2-style flags (translated, or one line and exit
status 2), the grouped --help, the README's flag table and its KITTI recipe."""
from __future__ import annotations

import dataclasses
import os
import pathlib
import re
import subprocess
import sys

import numpy as np

from training_fixtures import BATCH, HEIGHT, REPO, WIDTH, make_dataset, subprocess_env

from jaxdepth.data import splits as S
from jaxdepth.config import monodepth2 as F
from jaxdepth.config import METHODS, Config, DataConfig

TRAIN = str(REPO / "bin" / "train.py")
SHARED_SPLITS = REPO.parent / "shared" / "data" / "monodepth2_splits"

# Line counts of Monodepth2's split files, from the provenance table that comes with them.
LINES = {
    "eigen_zhou/train_files.txt": 39810, "eigen_zhou/val_files.txt": 4424,
    "eigen_full/train_files.txt": 45200, "eigen_full/val_files.txt": 1776,
    "odom/train_files.txt": 36671, "odom/val_files.txt": 4075,
    "odom/test_files_09.txt": 1590, "odom/test_files_10.txt": 1200,
    "benchmark/train_files.txt": 72084, "benchmark/val_files.txt": 6060,
    "benchmark/test_files.txt": 500,
    "eigen/test_files.txt": 697, "eigen_benchmark/test_files.txt": 652,
}
# Every option of Monodepth2's options.py (nianticlabs/monodepth2), written down here
# independently of jaxdepth's alias table.
MONODEPTH2_OPTIONS = (
    "data_path log_dir model_name split num_layers dataset png height width "
    "disparity_smoothness scales min_depth max_depth use_stereo frame_ids batch_size "
    "learning_rate num_epochs scheduler_step_size v1_multiscale avg_reprojection "
    "disable_automasking predictive_mask no_ssim weights_init pose_model_input pose_model_type "
    "no_cuda num_workers load_weights_folder models_to_load log_frequency save_frequency "
    "eval_stereo eval_mono disable_median_scaling pred_depth_scale_factor ext_disp_to_eval "
    "eval_split save_pred_disps no_eval eval_eigen_to_benchmark eval_out_dir post_process"
).split()


def train(*args, cwd=REPO, env=None, timeout=300):
    return subprocess.run([sys.executable, TRAIN] + [str(a) for a in args], capture_output=True,
                          text=True, cwd=cwd, env=env or subprocess_env(), timeout=timeout)


def dry_run(*args, **kw) -> dict:
    """The effective flags a command line comes to (bin/train.py --dry_run)."""
    res = train(*args, "--dry_run", **kw)
    assert res.returncode == 0, res.stderr
    return dict(line[2:].split("=", 1) for line in res.stdout.splitlines()
                if line.startswith("--"))


def fails_in_one_line(res, *needles):
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


# ------------------------------------------------------------------------------- splits

def test_shipped_splits_are_monodepth2s_files_and_every_line_parses():
    shipped = sorted(p.relative_to(S.splits_dir()).as_posix()
                     for p in S.splits_dir().rglob("*") if p.is_file())
    assert shipped == sorted(list(LINES) + [S.EIGEN_TO_BENCHMARK_IDS, S.KITTI_ARCHIVES])
    if SHARED_SPLITS.is_dir():
        for rel in shipped:
            assert (S.splits_dir() / rel).read_bytes() == (SHARED_SPLITS / rel).read_bytes(), rel
    for rel, n in LINES.items():
        raw = (S.splits_dir() / rel).read_bytes()
        assert raw.count(b"\n") == n and raw.endswith(b"\n"), rel
        samples, errors = S.read_split_file(S.splits_dir() / rel)
        assert len(samples) == n and not errors, rel
        assert [s.line for s in samples] == list(range(1, n + 1)), rel


def test_eigen_to_benchmark_ids_load_without_pickle_and_map_the_lines():
    ids = np.load(S.splits_dir() / S.EIGEN_TO_BENCHMARK_IDS, allow_pickle=False)
    assert ids.dtype.kind == "i" and ids.shape == (652,)
    assert np.array_equal(S.eigen_to_benchmark_ids(), ids)
    eigen, _ = S.read_split_file(S.splits_dir() / "eigen" / "test_files.txt")
    bench, _ = S.read_split_file(S.splits_dir() / "eigen_benchmark" / "test_files.txt")
    # each eigen_benchmark line is the eigen line the map names (frame written without zeros)
    assert [(eigen[i].folder, eigen[i].frame_index) for i in ids] == \
        [(b.folder, b.frame_index) for b in bench]


def test_every_monodepth2_split_name_resolves(tmp_path):
    from jaxdepth.training.datasets import split_file

    for name in ("eigen_zhou", "eigen_full", "odom", "benchmark"):   # Monodepth2's --split
        dataset = "kitti_odom" if name == "odom" else "kitti"
        cfg = Config(data=DataConfig(dataset=dataset, split=name, data_path=str(tmp_path)))
        for which in ("train", "val"):
            path = pathlib.Path(split_file(cfg, which))
            assert path == S.splits_dir() / name / f"{which}_files.txt"
    expect = {"eigen": "eigen/test_files.txt", "eigen_benchmark": "eigen_benchmark/test_files.txt",
              "benchmark": "benchmark/test_files.txt", "odom_9": "odom/test_files_09.txt",
              "odom_10": "odom/test_files_10.txt"}                   # its --eval_split
    for name, rel in expect.items():
        assert S.shipped_split_file(name) == S.splits_dir() / rel


def test_archive_list_covers_every_drive_and_date_of_the_raw_splits():
    names = {u.rsplit("/", 1)[1] for u in
             (S.splits_dir() / S.KITTI_ARCHIVES).read_text().split()}
    drives = set()
    for rel in LINES:
        if not rel.startswith(("odom", "benchmark/test")):
            drives |= {s.folder for s in S.read_split_file(S.splits_dir() / rel)[0]}
    assert {d.split("/")[1] + ".zip" for d in drives} | \
        {d.split("/")[0] + "_calib.zip" for d in drives} == names


def test_kitti_flagfiles_resolve_their_split_files(tmp_path):
    from jaxdepth.training.datasets import split_file

    files = sorted(REPO.glob("configs/kitti*.flags")) + \
        sorted(REPO.glob("configs/planes/kitti*.flags"))
    assert len(files) >= 20
    for path in files:
        got = dry_run("--flagfile", path.relative_to(REPO))
        cfg = Config(data=DataConfig(dataset=got["dataset"], split=got["split"],
                                     data_path=str(tmp_path)))
        for which in ("train", "val"):
            assert pathlib.Path(split_file(cfg, which)).parent == S.splits_dir() / got["split"]


# --------------------------------------------------------------------- Monodepth2's flags

def test_monodepth2_command_line_trains_into_log_dir_model_name(tmp_path):
    data = make_dataset(tmp_path / "data")
    res = train("--dataset", "synthetic", "--data_path", data, "--png",
                "--height", HEIGHT, "--width", WIDTH, "--batch_size", BATCH,
                "--scales", 0, 1, 2, 3, "--frame_ids", 0, -1, 1,
                "--log_dir", tmp_path / "logs", "--model_name", "mono_model",
                "--num_workers", 1, "--weights_init", "scratch", "--num_epochs", 50,
                # the tiny config's PoseCNN: the same compiled step as the other training tests
                "--pose_model_type", "posecnn",
                "--scheduler_step_size", 40, "--max_steps", 1, "--log_every", 1,
                "--image_every", 0, "--val_every", 0, "--checkpoint_every", 1000,
                "--keep_checkpoints", 2, "--progress=false")
    assert res.returncode == 0, res.stderr[-3000:]
    run_dir = tmp_path / "logs" / "mono_model"
    assert f"run directory: {run_dir}" in res.stdout
    got = dict(line[2:].split("=", 1) for line in (run_dir / "flags.txt").read_text().split())
    assert (got["run_dir"], got["img_ext"], got["scales"], got["frame_ids"],
            got["num_threads"], got["weights_init"], got["pose_num_layers"]) == (
        str(run_dir), ".png", "0,1,2,3", "0,-1,1", "1", "", "0")
    # absl did not take --log_dir as its log-file folder
    assert sorted(p.name for p in (tmp_path / "logs").iterdir()) == ["mono_model"]


def test_monodepth2_flags_translate_with_their_meaning(tmp_path):
    env = subprocess_env(HOME=str(tmp_path))
    assert dry_run("--model_name", "m", env=env)["run_dir"] == str(tmp_path / "tmp" / "m")
    assert dry_run("--log_dir", tmp_path / "L")["run_dir"] == str(tmp_path / "L" / "mdp")
    got = dry_run("--no_ssim", "--disable_automasking", "--num_workers", 5,
                  "--pose_model_type", "posecnn", "--weights_init", "scratch")
    assert (got["ssim_alpha"], got["automask"], got["num_threads"], got["pose_num_layers"],
            got["weights_init"]) == ("0.0", "False", "5", "0", "")
    got = dry_run("--pose_model_type", "separate_resnet", "--num_layers", 34)
    assert (got["num_layers"], got["pose_num_layers"]) == ("34", "34")
    # in order, as absl: the later setting wins, a flagfile's included
    assert dry_run("--png", "--img_ext", ".jpg")["img_ext"] == ".jpg"
    got = dry_run("--flagfile", "configs/kitti.flags", "--png", "--model_name", "x", env=env)
    assert (got["img_ext"], got["run_dir"], got["split"]) == (
        ".png", str(tmp_path / "tmp" / "x"), "eigen_zhou")
    res = train("--num_layers", 50, "--dry_run")
    assert res.returncode == 0 and "--pose_num_layers=50" in res.stderr


def test_weights_init_and_load_weights_folder(tmp_path):
    res = train("--weights_init", "pretrained", "--dry_run", cwd=tmp_path)
    fails_in_one_line(res, "--weights_init=pretrained", "bin/convert_weights.py",
                      "weights/resnet18_imagenet.npz")
    (tmp_path / "weights").mkdir()
    np.savez(tmp_path / "weights" / "resnet18_imagenet.npz", x=np.zeros(1))
    assert dry_run("--weights_init", "pretrained", cwd=tmp_path)["weights_init"] == \
        "weights/resnet18_imagenet.npz"
    converted, torch_folder = tmp_path / "converted", tmp_path / "weights_19"
    converted.mkdir()
    torch_folder.mkdir()
    for part in ("encoder", "depth", "pose_encoder", "pose"):
        np.savez(converted / f"{part}.npz", x=np.zeros(1))
        (torch_folder / f"{part}.pth").write_bytes(b"")
    assert dry_run("--load_weights_folder", converted)["weights_init"] == str(converted)
    fails_in_one_line(train("--load_weights_folder", torch_folder, "--dry_run"),
                      "--load_weights_folder", "bin/convert_weights.py", "--weights_init=")
    fails_in_one_line(train("--load_weights_folder", converted, "--models_to_load", "encoder",
                            "depth", "--dry_run"), "--models_to_load", "all four")


def test_unsupported_and_evaluation_flags_stop_in_one_line():
    values = {"pose_model_input": "all", "pose_model_type": "shared"}
    stopping = [m for m in F.MONODEPTH2_FLAGS if m.kind in ("refuse", "evaluate")]
    stopping += [m for m in F.MONODEPTH2_FLAGS if m.name in values]
    assert len(stopping) >= 18
    for m in stopping:
        args = [f"--{m.name}"] + ([] if m.value == "bool" else [values.get(m.name, "1")])
        line = fails_in_one_line(train(*args, "--dry_run"), f"train.py: --{m.name}")
        if m.kind == "evaluate":
            assert "bin/evaluate.py" in line
        for flag in re.findall(r"--\w+", m.jaxdepth):   # names the jaxdepth equivalent
            assert flag in line, (flag, line)
    # a store_true flag given as false changes nothing and is accepted
    assert dry_run("--use_stereo=false", "--v1_multiscale=false")["run_dir"] == "runs/default"
    fails_in_one_line(train("--batchsize", 3, "--dry_run"), "batchsize")
    fails_in_one_line(train("--flagfile", "configs/nope.flags"), "nope.flags")


# ----------------------------------------------------------------------- help and README

def test_help_groups_jaxdepth_flags_by_section_and_exits_0():
    res = train("--help")
    assert res.returncode == 0, res.stderr
    for section, cls in ((f.name, f.default_factory) for f in dataclasses.fields(Config)):
        assert f"\n{section}: " in res.stdout, section
        for field in dataclasses.fields(cls):
            assert f"  --{field.name} (default:" in res.stdout, field.name
    assert "  --log_dir -> --run_dir=<log_dir>/<model_name>" in res.stdout
    method_help = res.stdout.split("  --method ", 1)[1].split("\n  --", 1)[0]
    assert all(name in method_help for name in METHODS)
    assert "logtostderr" not in res.stdout and "only_check_args" not in res.stdout  # absl's
    full = train("--helpfull")
    assert full.returncode == 0 and "logtostderr" in full.stdout and "--batch_size" in full.stdout


def test_method_choices_are_the_registered_methods():
    from jaxdepth import methods

    assert sorted(METHODS) == methods.available()


def test_readme_flag_table_is_generated_from_the_alias_table():
    readme = (REPO / "README.md").read_text()
    begin = readme.index("<!-- monodepth2-flags: generated")
    table = readme[readme.index("\n", begin) + 1:readme.index("<!-- monodepth2-flags: end -->")]
    assert table == F.monodepth2_flags_markdown()
    assert sorted(m.name for m in F.MONODEPTH2_FLAGS) == sorted(MONODEPTH2_OPTIONS)


def test_readme_kitti_recipe():
    readme = (REPO / "README.md").read_text()
    kitti = readme.split("\n## KITTI\n", 1)[1].split("\n## ", 1)[0]
    for text in ("splits/kitti_archives_to_download.txt", "unzip",
                 "find kitti_data/ -name '*.png' | parallel 'convert -quality 92 "
                 "-sampling-factor 2x2,1x1,1x1 {.}.png {.}.jpg && rm {}'", "--img_ext .png",
                 "python bin/train.py --flagfile configs/kitti.flags --data_path kitti_data\n"):
        assert text in kitti, text
    assert "wget" not in kitti


def test_no_reference_to_documents_that_do_not_ship():
    paths = [REPO / "README.md", REPO / "benchmarks" / "README.md"]
    for folder in ("jaxdepth", "bin", "configs", "tests", "scripts"):
        paths += [p for p in (REPO / folder).rglob("*") if p.suffix in (".py", ".flags", ".md",
                                                                         ".sh")]
    pattern = re.compile(r"methods\.md|ecosystem\.md|performance\.md|DESIGN(\.md| doc)|"
                         r"STYLE\.md|design document")
    here = pathlib.Path(__file__).resolve()
    hits = [f"{p.relative_to(REPO)}:{n}" for p in paths if p.is_file() and p.resolve() != here
            for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
            if pattern.search(line)]
    assert not hits, hits


def test_no_cuda_selects_the_cpu_backend(monkeypatch):
    monkeypatch.delenv("JAX_PLATFORMS", raising=False)
    argv, _ = F.translate_monodepth2_argv(["train.py", "--no_cuda", "--batch_size", "4"])
    assert argv == ["train.py", "--batch_size", "4"]
    assert os.environ["JAX_PLATFORMS"] == "cpu"
