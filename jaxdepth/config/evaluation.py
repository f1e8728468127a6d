"""The flags of the evaluation tools (bin/evaluate.py, evaluate_pose.py, export_gt_depth.py,
infer.py, reconstruct.py): one dataclass of `setting` fields per script, which the script
defines with `define_flags(X)` and reads with the reader below; and bin/evaluate.py's
Monodepth2 flags (evaluate_depth.py's options) folded into jaxdepth's (`fold_monodepth2`).
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Optional

from absl import app

from jaxdepth.config.errors import ConfigError
from jaxdepth.config.extensions import POINT_ESTIMATES
from jaxdepth.config.fields import setting
from jaxdepth.config.flags import FLAGS, from_flags
from jaxdepth.config.monodepth2 import MONODEPTH2_PARTS
from jaxdepth.data.gt_export import DEFAULT_GT
from jaxdepth.data.splits import SHIPPED_SPLITS, splits_dir

# VDN's --point_estimate at evaluation ("" = the checkpoint's).
POINT_ESTIMATE_CHOICES = ("",) + POINT_ESTIMATES
POINT_ESTIMATE_HELP = ("VDN: the depth of the posterior to score: mode (VDN Eq. 8), median or "
                       "location (1 / the disparity location); default: the checkpoint's "
                       "--point_estimate (mode unless trained otherwise)")
MODEL_HELP = ("run directory or checkpoint folder, or a Monodepth2 weights folder (encoder.pth, "
              "depth.pth, or their .npz conversion)")


@dataclass(frozen=True)
class EvaluateFlags:
    """bin/evaluate.py: the model or disparities to score, the split and its ground truth,
    the sections of the table; and Monodepth2's evaluation flags (options.py), same meaning."""
    checkpoint: Optional[str] = setting(None, MODEL_HELP)
    data_path: Optional[str] = setting(None, "KITTI raw root (or synthetic data root); default, "
                                       "as Monodepth2: kitti_data/ in the repository")
    split: str = setting("", "a split shipped in splits/ (eigen, eigen_benchmark, benchmark; "
                         "same as Monodepth2's --eval_split)")
    split_file: str = setting("", "a split file (overrides --split)")
    gt: str = setting("", "ground truth: velodyne scans (Eigen) or improved / dense PNGs; "
                      "default from the split (eigen: velodyne, eigen_benchmark: improved)",
                      choices=("", "velodyne", "improved"))
    gt_depths: str = setting("", "exported gt_depths.npz (bin/export_gt_depth.py, or "
                             "Monodepth2's); default with --eval_split: "
                             "splits/<split>/gt_depths.npz where it exists, as Monodepth2")
    scaling: str = setting("median", "per-image median scaling (monocular), none (metric "
                           "models), or both", choices=("median", "none", "both"))
    baselines: bool = setting(False, "also report a constant-depth predictor (and the mean "
                              "training depth map with --train_split_file)")
    train_split_file: str = setting("", "training split for the mean-depth-map baseline")
    img_ext: str = setting("", "image extension (default: detected)")
    batch_size: int = setting(4, "prediction batch size")
    output: str = setting("", "write the results as JSON here")
    uncertainty: bool = setting(False, "add AUSE / AURG (abs_rel, rmse, a1) to the table and "
                                "write sparsification PNGs next to --output (else into the run "
                                "directory)")
    num_test_samples: int = setting(0, "VDN: posterior samples for the depth variance (0 = the "
                                    "checkpoint's --num_test_samples)")
    point_estimate: str = setting("", POINT_ESTIMATE_HELP,
                                  choices=POINT_ESTIMATE_CHOICES)
    materials: bool = setting(False, "with --uncertainty on synthetic data: uncertainty on "
                              "textureless vs textured materials (also <output>_materials.json)")
    multiframe: bool = setting(False, "ManyDepth: + previous frame (first frames: 1 frame)")
    moving_objects: bool = setting(False, "synthetic data: errors on moving-object pixels vs "
                                   "the static scene, and on frames with / without moving "
                                   "objects (also <output>_moving.json)")
    test_zoom: float = setting(1.0, "zoom every test image as the training's zoom "
                               "augmentation does: keep this centre fraction of each axis, "
                               "resize it back, and score on the same window of the ground "
                               "truth (1 = no zoom; does a metric model read its scale off the "
                               "image content?)")
    # Monodepth2's evaluation flags (options.py), same meaning.
    load_weights_folder: Optional[str] = setting(
        None, "Monodepth2: the model to evaluate (same as --checkpoint): a Monodepth2 weights "
        "folder or a jaxdepth run directory")
    eval_split: str = setting(
        "", "Monodepth2: the shipped split (same as --split; default eigen with "
        "--load_weights_folder / --ext_disp_to_eval); benchmark writes KITTI benchmark PNGs "
        "instead of scoring; odom_9 / odom_10: bin/evaluate_pose.py",
        choices=("", "eigen", "eigen_benchmark", "benchmark", "odom_9", "odom_10"))
    eval_mono: bool = setting(False, "Monodepth2: monocular model, per-image median scaling "
                              "(the default)")
    eval_stereo: bool = setting(False, "Monodepth2: stereo model: no median scaling, depths "
                                "x 5.4 (--scaling=none --pred_depth_scale_factor=5.4)")
    disable_median_scaling: bool = setting(False, "Monodepth2: same as --scaling=none")
    pred_depth_scale_factor: float = setting(1.0, "Monodepth2: multiply predicted depths by "
                                             "this before any median scaling")
    post_process: bool = setting(False, "Monodepth2: average the disparity with that of the "
                                 "mirrored image, with Monodepth's edge ramps (two forward "
                                 "passes)")
    save_pred_disps: bool = setting(False, "Monodepth2: write the (N, H, W) disparities at the "
                                    "network's resolution to disps_<split>_split.npy in "
                                    "--eval_out_dir (default: the model folder)")
    eval_out_dir: str = setting("", "Monodepth2: folder for --save_pred_disps and the "
                                "benchmark PNGs (default: the model folder)")
    ext_disp_to_eval: str = setting("", "Monodepth2: an (N, H, W) .npy of disparities to score "
                                    "by the same protocol (beside the model's with a model)")
    eval_eigen_to_benchmark: bool = setting(
        False, "Monodepth2: --ext_disp_to_eval holds eigen split disparities; score the "
        "eigen_benchmark lines among them (splits/benchmark/eigen_to_benchmark_ids.npy)")
    models_to_load: tuple = setting(("encoder", "depth", "pose_encoder", "pose"),
                                    "Monodepth2: accepted; evaluation reads encoder and depth, "
                                    "as Monodepth2's")
    num_workers: Optional[int] = setting(None, "Monodepth2: data-loading workers (jaxdepth: "
                                         "loader threads, default 2)", lower_bound=0)
    png: bool = setting(False, "Monodepth2: the images are .png (same as --img_ext=.png)")

    @property
    def split_name(self) -> str:
        """The split's name in Monodepth2's disps_<split>_split.npy: --split, else the split
        file's stem."""
        return self.split or os.path.splitext(os.path.basename(self.split_file))[0]

    @property
    def out_dir(self) -> str:
        """Where --save_pred_disps and the benchmark PNGs go: --eval_out_dir, else the model
        folder."""
        return self.eval_out_dir or (self.checkpoint or "")


def _repo_path(*parts) -> str:
    """A path in the repository (beside `splits/`)."""
    return os.path.join(os.path.dirname(str(splits_dir())), *parts)


def fold_monodepth2(opts: EvaluateFlags, given=frozenset()) -> EvaluateFlags:
    """bin/evaluate.py's flags with Monodepth2's folded into jaxdepth's, or a ConfigError
    naming the conflict. given: the names of the flags on the command line (a default and an
    explicit equal value can conflict differently).

    In the result: `checkpoint` is the model (--checkpoint or --load_weights_folder, "" with
    --ext_disp_to_eval alone), `ext_disp_to_eval` has ~ expanded, `split` is the shipped split
    (--split, --eval_split, or Monodepth2's default eigen), `gt` and `gt_depths` the ground
    truth (the split's default, Monodepth2's shipped gt_depths.npz), `scaling`,
    `pred_depth_scale_factor` and `img_ext` include --eval_stereo, --disable_median_scaling
    and --png, `data_path` defaults to kitti_data/ in the repository and `num_workers` to 2.
    """
    model = opts.checkpoint or ""
    if opts.load_weights_folder:
        lwf = os.path.expanduser(opts.load_weights_folder)
        if model and os.path.abspath(model) != os.path.abspath(lwf):
            raise ConfigError(f"--load_weights_folder={lwf} and --checkpoint={model}: two "
                              "models; give one (they mean the same)")
        model = lwf
    ext = os.path.expanduser(opts.ext_disp_to_eval)
    if not model and not ext:
        raise ConfigError("give the model: --checkpoint (or Monodepth2's --load_weights_folder)"
                          ", or --ext_disp_to_eval FILE.npy")
    if opts.eval_split in ("odom_9", "odom_10"):
        raise ConfigError(f"--eval_split={opts.eval_split}: Monodepth2's odometry (pose) split;"
                          f" run bin/evaluate_pose.py --checkpoint={model or 'MODEL'} "
                          f"--sequences={opts.eval_split[5:]}")
    if opts.split and opts.eval_split and opts.split != opts.eval_split:
        raise ConfigError(f"--split={opts.split} and --eval_split={opts.eval_split}: give one")
    split = opts.split or opts.eval_split
    if not split and not opts.split_file:
        if not (opts.load_weights_folder or ext):
            raise app.UsageError("give --split or --split_file")
        split = "eigen"                                   # Monodepth2's default --eval_split
    bad = sorted(set(opts.models_to_load) - set(MONODEPTH2_PARTS))
    if bad:
        raise ConfigError(f"--models_to_load: unknown {bad}; Monodepth2's are "
                          f"{list(MONODEPTH2_PARTS)}")
    scaling, factor = opts.scaling, opts.pred_depth_scale_factor
    if opts.eval_mono and opts.eval_stereo:
        raise ConfigError("--eval_mono and --eval_stereo: choose one")
    if opts.eval_stereo or opts.disable_median_scaling:
        flag = "--eval_stereo" if opts.eval_stereo else "--disable_median_scaling"
        if "scaling" in given and scaling != "none":
            raise ConfigError(f"{flag} turns median scaling off, but --scaling={scaling}")
        scaling = "none"
    if opts.eval_stereo:
        if "pred_depth_scale_factor" in given and factor != 5.4:
            raise ConfigError(f"--eval_stereo scales depths by 5.4 (Monodepth2), but "
                              f"--pred_depth_scale_factor={factor:g}: give one")
        factor = 5.4
    if factor <= 0:
        raise ConfigError(f"--pred_depth_scale_factor={factor:g}: must be > 0")
    img_ext = opts.img_ext
    if opts.png:
        if img_ext and img_ext != ".png":
            raise ConfigError(f"--png and --img_ext={img_ext}: give one")
        img_ext = ".png"
    if opts.eval_eigen_to_benchmark and not ext:
        raise ConfigError("--eval_eigen_to_benchmark selects eigen_benchmark maps from "
                          "--ext_disp_to_eval: give the file (evaluate a model on "
                          "--eval_split=eigen_benchmark directly)")
    if (opts.save_pred_disps or split == "benchmark") and not (opts.eval_out_dir or model):
        raise ConfigError("--save_pred_disps / --eval_split=benchmark: give --eval_out_dir "
                          "(there is no model folder to write into)")
    gt_file = opts.gt_depths
    if not gt_file and opts.eval_split:
        shipped = _repo_path("splits", opts.eval_split, "gt_depths.npz")
        gt_file = shipped if os.path.isfile(shipped) else ""
    if model and not os.path.exists(model):
        flag = "load_weights_folder" if opts.load_weights_folder else "checkpoint"
        raise ConfigError(f"--{flag}={model}: no such run directory or Monodepth2 weights "
                          "folder")
    data_path = opts.data_path or _repo_path("kitti_data")
    needs_data = (model or (not gt_file and split != "benchmark")
                  or (opts.baselines and opts.train_split_file))
    if needs_data and not os.path.isdir(data_path):
        raise ConfigError(f"--data_path={data_path}: no such folder"
                          f"{'' if opts.data_path else ' (the default, as Monodepth2)'}")
    return dataclasses.replace(
        opts, checkpoint=model, ext_disp_to_eval=ext, split=split,
        gt=opts.gt or DEFAULT_GT.get(split, "velodyne"), gt_depths=gt_file, scaling=scaling,
        pred_depth_scale_factor=factor, img_ext=img_ext, data_path=data_path,
        num_workers=2 if opts.num_workers is None else opts.num_workers)


def evaluate_from_flags(fl=FLAGS) -> EvaluateFlags:
    """bin/evaluate.py's parsed flags, Monodepth2's folded in (`fold_monodepth2`)."""
    given = frozenset(f.name for f in dataclasses.fields(EvaluateFlags) if fl[f.name].present)
    return fold_monodepth2(from_flags(EvaluateFlags, fl), given)


@dataclass(frozen=True)
class EvaluatePoseFlags:
    """bin/evaluate_pose.py: the checkpoint whose pose network is scored, and the sequences."""
    checkpoint: Optional[str] = setting(None, "run directory or checkpoint folder",
                                        required=True)
    data_path: Optional[str] = setting(None, "KITTI odometry root (sequences/, poses/), or the "
                                       "KITTI raw / synthetic root with --split_file",
                                       required=True)
    sequences: tuple = setting((9, 10), "odometry sequences (shipped splits/odom/"
                               "test_files_NN.txt)")
    split_file: str = setting("", "KITTI raw layout split instead of odometry sequences; "
                              "ground truth from the oxts poses")
    img_ext: str = setting("", "image extension (default: detected)")
    batch_size: int = setting(8, "prediction batch size")
    output: str = setting("", "write the results as JSON here")


@dataclass(frozen=True)
class ExportGtDepthFlags:
    """bin/export_gt_depth.py: the split whose ground truth is written, and where."""
    data_path: Optional[str] = setting(None, "root of the KITTI raw tree", required=True)
    split: str = setting("", f"a split shipped in splits/: {', '.join(SHIPPED_SPLITS)}")
    split_file: str = setting("", "a split file (instead of --split)")
    gt: str = setting("auto", "ground-truth source", choices=("auto", "velodyne", "improved"))
    output: Optional[str] = setting(None, "output .npz (key 'data': one depth map per split "
                                    "line)", required=True)

    def validate(self) -> ExportGtDepthFlags:
        if bool(self.split) == bool(self.split_file):
            raise app.UsageError("give exactly one of --split or --split_file")
        return self


@dataclass(frozen=True)
class InferFlags:
    """bin/infer.py: the model; the images are the positional arguments."""
    checkpoint: Optional[str] = setting(None, MODEL_HELP, required=True)
    output_dir: str = setting("", "where to write (default: beside the inputs)")
    point_estimate: str = setting("", POINT_ESTIMATE_HELP, choices=POINT_ESTIMATE_CHOICES)


@dataclass(frozen=True)
class ProbePosteriorFlags:
    """bin/probe_posterior.py: the VDN checkpoint and the images to probe it on."""
    checkpoint: Optional[str] = setting(None, "VDN run directory or checkpoint folder.",
                                        required=True)
    data_path: Optional[str] = setting(None, "KITTI raw root (or synthetic data root).",
                                       required=True)
    split_file: Optional[str] = setting(None, "Split file whose target frames are probed.",
                                        required=True)
    max_images: int = setting(64, "Probe the first this many images of the split.")
    batch_size: int = setting(4, "Prediction batch size.")
    img_ext: str = setting("", "Image extension (default: detected).")
    output: str = setting("", "Also write the probe as JSON here.")
    gradients: bool = setting(
        False, "Also split the training loss's gradient on the split's first batch: per "
        "parameter group, the norms of the photometric and the weighted KL gradients, at the "
        "checkpoint and at the run's initialisation.")


@dataclass(frozen=True)
class PlaneSweepFlags:
    """bin/plane_sweep.py: the split, the resolution and the depth hypotheses of the
    ground-truth-pose plane sweep (the ceiling of a two-frame cost volume)."""
    data_path: Optional[str] = setting(None, "KITTI raw root (or synthetic data root).",
                                       required=True)
    split_file: Optional[str] = setting(None, "Split file; its lines with a previous frame "
                                        "are swept.", required=True)
    height: int = setting(192, "Image height the sweep starts from (a training --height).")
    width: int = setting(640, "Image width the sweep starts from (a training --width).")
    strides: tuple = setting(("4", "1"), "Sweep at (height, width) / each of these (4: "
                             "ManyDepth's cost-volume resolution).")
    num_bins: int = setting(96, "Depth hypotheses, linear in depth.")
    min_depth: float = setting(1.0, "Nearest hypothesis (m).")
    max_depth: float = setting(80.0, "Farthest hypothesis (m).")
    gt: str = setting("velodyne", "Ground truth: velodyne scans (Garg crop) or improved / dense "
                      "PNGs.", choices=("velodyne", "improved"))
    batch_size: int = setting(4, "Batch size.")
    img_ext: str = setting("", "Image extension (default: detected).")
    output: str = setting("", "Also write the rows as JSON here.")
    progress: bool = setting(True, "Show progress bars.")

    @property
    def stride_values(self) -> tuple:
        """--strides as positive integers (app.UsageError naming the flag otherwise)."""
        try:
            values = tuple(int(k) for k in self.strides)
        except ValueError:
            values = ()
        if not values or min(values) < 1:
            raise app.UsageError(f"--strides={','.join(self.strides)}: expected positive "
                                 "integers, e.g. 4,1")
        return values


@dataclass(frozen=True)
class CompareReconstructionsFlags:
    """bin/compare_reconstructions.py: bin/reconstruct.py's summaries of one scene."""
    inputs: tuple = setting((), "reconstruction.json files of bin/reconstruct.py (or their "
                            "folders), one per model, of the same scene; label=path names a "
                            "row (default: its --method)")
    output_dir: Optional[str] = setting(None, "Folder for comparison.{md,csv} and "
                                        "comparison_curves.png.", required=True)
    keep: float = setting(70.0, "Percent of pixels kept in the masked columns, least "
                          "uncertain first (one of the --keep values the reconstructions "
                          "fused; VDN does not state its own).")


@dataclass(frozen=True)
class ReconstructFlags:
    """bin/reconstruct.py: the checkpoint, the ScanNet scene, fusion and scoring."""
    checkpoint: Optional[str] = setting(None, "Run directory or checkpoint folder.",
                                        required=True)
    scene: Optional[str] = setting(None, "Scene folder in the ScanNet export layout.",
                                   required=True)
    output_dir: str = setting("", "Output folder (default <run_dir>/reconstruction/<scene>).")
    voxel_size: float = setting(0.05, "TSDF voxel size (m).")
    truncation: float = setting(0.20, "TSDF truncation distance (m).")
    frame_stride: int = setting(10, "Fuse every n-th frame.")
    keep: tuple = setting(("100", "90", "80", "70", "60", "50", "40", "30"),
                          "Percent of pixels kept, least uncertain first (models with "
                          "uncertainty).")
    scaling: str = setting("auto", "Per-image median scaling: auto = median for pose-network "
                           "(monocular) checkpoints, none for ground-truth-pose ones.",
                           choices=("auto", "median", "none"))
    eps: float = setting(0.05, "Distance threshold of precision / recall (m).")
    max_fuse_depth: float = setting(8.0, "Pixels deeper than this are not fused (0 = all).")
    point_estimate: str = setting("", POINT_ESTIMATE_HELP,
                                  choices=POINT_ESTIMATE_CHOICES)
    batch_size: int = setting(4, "Prediction batch size.")
    progress: bool = setting(True, "Show progress bars.")

    @property
    def keep_percents(self) -> tuple:
        """--keep as numbers (app.UsageError naming the flag otherwise)."""
        try:
            return tuple(float(k) for k in self.keep)
        except ValueError:
            raise app.UsageError(f"--keep={','.join(self.keep)}: expected numbers") from None
