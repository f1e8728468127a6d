"""All absl flags of jaxdepth, defined once and read once into a frozen `Config`.

Every field of the `Config` sections is a flag of the same name (so ``--batch_size`` sets
``cfg.optim.batch_size``); flagfiles in ``configs/`` are lists of such flags. Tuple fields take
comma-separated values (``--frame_ids=0,-1,1``). Only `config_from_flags` reads ``FLAGS``.
"""
from __future__ import annotations

import dataclasses
import os
import sys

from absl import flags

from jaxdepth.data.splits import TRAIN_SPLITS
from jaxdepth import config as cfg_lib
from jaxdepth.config.fields import help_of

FLAGS = flags.FLAGS

_HELP = {
    "dataset": "kitti | kitti_odom | synthetic | scannet (SensReader export, VDN protocol) | "
               "synthetic_scannet (indoor rooms in the ScanNet layout, generated when absent)",
    "data_path": "root of the KITTI raw tree (or where synthetic data is generated)",
    "split": "split name: a folder with train_files.txt / val_files.txt under splits/ "
             "(shipped: " + ", ".join(TRAIN_SPLITS) + ") or <data_path>/splits",
    "train_split_file": "explicit training split file (overrides --split)",
    "val_split_file": "explicit validation split file (overrides --split)",
    "height": "training image height (multiple of 32)",
    "width": "training image width (multiple of 32)",
    "frame_ids": "frames of a sample relative to the target, target first",
    "img_ext": "image extension of the dataset (.jpg or .png)",
    "num_threads": "loader threads",
    "skip_bad_samples": "skip (and count) unreadable samples instead of stopping",
    "color_jitter": "Monodepth2's colour jitter (p = 0.5, one draw per sample)",
    "flip": "horizontal flip augmentation (p = 0.5)",
    "zoom_prob": "probability of the zoom (centre-crop) augmentation",
    "synthetic_sequences": "synthetic data: number of sequences generated when absent",
    "synthetic_frames": "synthetic data: frames per sequence",
    "synthetic_width": "synthetic data: rendered width",
    "synthetic_height": "synthetic data: rendered height",
    "num_layers": "depth encoder ResNet depth (18, 34, 50)",
    "pose_num_layers": "pose encoder ResNet depth (18, 34, 50), or 0 for the small PoseCNN "
                       "of Zhou et al. (Monodepth2's --pose_model_type posecnn)",
    "weights_init": "ImageNet ResNet weights (.npz) converted by bin/convert_weights.py, or a "
                    "converted Monodepth2 model folder; empty = scratch (Monodepth2's "
                    "values: pretrained = weights/resnet<num_layers>_imagenet.npz, "
                    "scratch = empty)",
    "scales": "decoder scales used in the loss",
    "min_depth": "minimum depth of the disparity range (m)",
    "max_depth": "maximum depth of the disparity range (m)",
    "pose_source": "net: poses from the pose network | gt: the dataset's ground-truth poses "
                   "(ScanNet protocol; KITTI from oxts), no pose network is built",
    "init_depth": "monodepth2 / vdn: initialise the disparity (location) heads' bias so that "
                  "a fresh network predicts about this depth (metres; 0 = Monodepth2's "
                  "initialisation, where the sigmoid starts at 0.5, i.e. about 2 min_depth)",
    "method": "training method: " + " | ".join(cfg_lib.METHODS),
    "ssim_alpha": "SSIM weight in the photometric error (0 = L1 only)",
    "disparity_smoothness": "edge-aware smoothness weight",
    "automask": "Monodepth2 auto-masking of static pixels",
    "automask_warmup_epochs": "with --automask, train this many epochs without it first: from "
                              "random weights the identity wins most pixels and the automask "
                              "keeps the networks there (0 = automask from the first step)",
    "identity_noise": "std of the tie-breaking noise added to the identity errors",
    "sampling": "where the photometric warps read: centers (at the projected pixel, "
                "grid_sample with align_corners=True, as Monodepth2 on PyTorch 0.4.1 and "
                "ManyDepth) | monodepth2_torch13 (Monodepth2's code on PyTorch >= 1.3: "
                "x * W / (W - 1) - 0.5, likewise y; for loss-for-loss comparisons with such "
                "runs; monodepth2, vdn, planes and the uncertainty baselines)",
    "batch_size": "global batch size (split over all devices and processes)",
    "learning_rate": "Adam learning rate",
    "num_epochs": "training epochs",
    "scheduler_step_size": "epochs before the learning rate is multiplied by --lr_decay",
    "lr_decay": "learning-rate decay factor",
    "max_steps": "stop after this many steps (0 = full schedule)",
    "run_dir": "run directory: checkpoints, logs, effective flags",
    "seed": "random seed (initialisation, data order, augmentation, noise)",
    "resume": "resume from the latest checkpoint in --run_dir",
    "overwrite": "start over in a --run_dir that already holds checkpoints (deletes them and "
                 "its tensorboard logs); without it (or --resume) such a run_dir is refused",
    "log_every": "steps between scalar logs",
    "image_every": "steps between image logs",
    "val_every": "steps between validation passes (0 = never)",
    "val_batches": "validation batches per pass (0 = all)",
    "checkpoint_every": "steps between checkpoints",
    "keep_checkpoints": "number of latest checkpoints kept (plus the best)",
    "progress": "show progress bars",
    "coordinator_address": "multi-host: host:port of process 0",
    "num_processes": "multi-host: number of processes",
    "process_id": "multi-host: index of this process",
    "evaluate_after": "evaluate on the test split after training and print a table",
    "compilation_cache": "persistent XLA compilation cache, so a rerun of the same config "
                         "skips the compiles: auto ($JAX_COMPILATION_CACHE_DIR, else "
                         "$XDG_CACHE_HOME/jaxdepth/xla, else ~/.cache/jaxdepth/xla), a folder, "
                         "or off (always off with several processes)",
    # metric scale (any method): velocity / GPS-to-scale terms on the pose translations
    "velocity_weight": "weight of PackNet's velocity term | ||t|| - |v| dt | (0 = off; 0.1 in "
                       "PackNet); needs oxts speed and timestamps",
    "velocity_warmup_epochs": "the velocity term has --velocity_warmup_weight in the first "
                              "this many epochs, --velocity_weight after (0 = constant)",
    "velocity_warmup_weight": "the velocity term's weight during --velocity_warmup_epochs",
    "gps_weight": "weight of the G2S GPS-to-scale term (||G|| / ||t|| - 1)^2 (0 = off); needs "
                  "oxts GPS",
    "gps_weight_schedule": "G2S weight: constant | g2s_epoch (times exp(epoch - num_epochs + 1), "
                           "the reference's schedule)",
    "gps_drop_altitude": "G2S on the horizontal distance only (camera x, z vs east, north)",
    # VDN and the uncertainty baselines (--method vdn | photometric_uncertainty | discrete |
    # self_teaching)
    "num_samples": "VDN: posterior samples per training step (S)",
    "num_test_samples": "VDN: posterior samples for the depth variance at evaluation",
    "prior": "VDN prior: vamp (VampPrior over --num_pseudo_inputs pseudo-images) | fixed "
             "(truncated normal, loc 0.5, scale 2.0)",
    "num_pseudo_inputs": "VDN: number of VampPrior pseudo-images (K)",
    "kl_weight": "VDN: weight of the KL term; KL and photometric term are both means over "
                 "pixels, so 1 is the exact ELBO of the likelihood exp(-sum of errors)",
    "sample_batch": "VDN: posterior samples per rematerialised lax.map chunk (0 = one vmap "
                    "over all samples; smaller values trade time for memory)",
    "scale_init": "VDN: posterior scale (scaled-disparity units) the scale head starts from",
    "scale_gain": "VDN: scale = clip(scale_init + scale_gain * linear head output, 1e-6, 3); "
                  "the head's initial output is about +-0.3, so the initial scale spreads by "
                  "+-0.3 scale_gain",
    "num_bins": "discrete: number of disparity bins",
    "teacher_checkpoint": "self_teaching: run directory of the trained Monodepth2 teacher",
    # plane fitting (--method planes)
    "input_channels": "planes: depth-encoder input, 3 (RGB) | 4 (RGB + superpixel boundary map) "
                      "| 6 (RGB + per-superpixel mean colour)",
    "superpixel_method": "planes: felzenszwalb | slic (cached by bin/precompute_superpixels.py, "
                         "else computed while loading)",
    "felzenszwalb_scale": "planes: Felzenszwalb scale (larger = larger superpixels)",
    "felzenszwalb_sigma": "planes: Felzenszwalb Gaussian pre-smoothing",
    "felzenszwalb_min_size": "planes: Felzenszwalb minimum superpixel size (pixels)",
    "slic_segments": "planes: SLIC number of segments",
    "slic_compactness": "planes: SLIC compactness",
    "slic_sigma": "planes: SLIC Gaussian pre-smoothing (the paper prints 80, likely a typo "
                  "for 0.8)",
    "n2d": "planes: Normal-to-Depth, a 3-channel plane head whose inverse depth n^T K^-1 p "
           "replaces the disparity head",
    "smoothness": "planes: smoothness term, monodepth2 (edge-aware) | binary (Eq. 7) | "
                  "continuous (Eq. 8)",
    "binary_join_threshold": "planes: binary mask keeps smoothing across superpixel edges whose "
                             "image gradient is below this (0 = Eq. 7)",
    "normal_loss_weight": "planes: weight alpha of the normal loss (Eq. 10); 0 disables it",
    "normal_loss_kind": "planes: l1 (Eq. 10) | std (per-superpixel standard deviation)",
    # multi-frame depth (--method manydepth)
    "num_depth_bins": "manydepth: depth hypotheses of the cost volume",
    "hypotheses_per_step": "manydepth: hypotheses the cost volume warps at once (a scan over "
                           "chunks of this size; 1 is fastest on CPU; 0: all in one vmap, "
                           "for accelerators)",
    "matching_border": "manydepth: cost-volume samples this close to the lookup map's edge "
                       "are invalid (pixels)",
    "depth_bin_momentum": "manydepth: moving-average weight of the old adaptive depth range",
    "min_depth_bin_init": "manydepth: initial lower end of the adaptive depth range (m)",
    "max_depth_bin_init": "manydepth: initial upper end of the adaptive depth range (m)",
    "static_camera_prob": "manydepth: per-sample probability of the static-camera augmentation",
    "missing_frame_prob": "manydepth: per-sample probability of the missing-frame augmentation",
    "freeze_teacher_epoch": "manydepth: epoch from which the teacher, the pose network and the "
                            "adaptive depth range are frozen",
    "consistency_weight": "manydepth: weight of the L1 consistency loss to the teacher",
    "multi_pose_gradient": "manydepth: the multi-frame reprojection loss also trains the pose "
                           "network; false (the reference): poses are constants in that loss",
}

# one flag per field of every Config section (field names are unique across sections)
_SECTIONS = tuple((f.name, f.default_factory) for f in dataclasses.fields(cfg_lib.Config))


def _define(name, default, help_, meta=None, fl=FLAGS):
    meta = meta or {}
    if meta.get("multi"):
        flags.DEFINE_multi_string(name, list(default) if default else None, help_, flag_values=fl)
    elif meta.get("choices"):
        flags.DEFINE_enum(name, default, list(meta["choices"]), help_, flag_values=fl)
    elif isinstance(default, bool):
        flags.DEFINE_bool(name, default, help_, flag_values=fl)
    elif isinstance(default, int):
        flags.DEFINE_integer(name, default, help_, flag_values=fl)
    elif isinstance(default, float):
        flags.DEFINE_float(name, default, help_, flag_values=fl)
    elif isinstance(default, tuple):
        flags.DEFINE_list(name, [str(v) for v in default], help_, flag_values=fl)
    else:
        flags.DEFINE_string(name, default, help_, flag_values=fl)
    if meta.get("required"):
        flags.mark_flag_as_required(name, flag_values=fl)


def define_flags(cls, fl=FLAGS) -> None:
    """Defines one absl flag per field of the dataclass `cls`, named as the field, with the
    field's default and `setting` help, choices and requiredness (idempotent: a flag already
    defined is kept)."""
    for f in dataclasses.fields(cls):
        if f.name not in fl:
            _define(f.name, f.default, _HELP.get(f.name) or help_of(f), f.metadata, fl)


def from_flags(cls, fl=FLAGS):
    """An instance of the dataclass `cls` from the parsed flags of its fields (tuple and
    repeated fields as tuples, items converted to the field's item type)."""
    kwargs = {}
    for f in dataclasses.fields(cls):
        value = fl[f.name].value
        if isinstance(f.default, tuple) or f.metadata.get("multi"):
            item = f.metadata.get("item") or (int if f.default and isinstance(f.default[0], int)
                                              else str)
            value = _int_tuple(f.name, value) if item is int else tuple(value or ())
        kwargs[f.name] = value
    return cls(**kwargs)


def define_train_flags():
    """Defines one flag per `Config` field (idempotent)."""
    for _, cls in _SECTIONS:
        define_flags(cls)


def _int_tuple(name, values):
    try:
        return tuple(int(v) for v in values)
    except ValueError:
        raise cfg_lib.ConfigError(f"--{name}={','.join(values)}: expected integers") from None


def config_from_flags(fl=FLAGS) -> cfg_lib.Config:
    """Reads the parsed flags into a validated `Config`."""
    sections = {section: from_flags(cls, fl) for section, cls in _SECTIONS}
    return cfg_lib.validate(cfg_lib.Config(**sections))


def effective_flags(fl=FLAGS) -> str:
    """The flags of jaxdepth's `Config` as a flagfile (written into the run directory)."""
    lines = []
    for _, cls in _SECTIONS:
        for f in dataclasses.fields(cls):
            v = fl[f.name].value
            if isinstance(v, list):
                v = ",".join(v)
            lines.append(f"--{f.name}={v}")
    return "\n".join(lines) + "\n"


def quiet_library_logs(fl=FLAGS):
    """Orbax logs every save / restore at INFO through absl; show warnings only unless the
    user asked for more with --verbosity."""
    from absl import logging

    if "verbosity" not in fl or not fl["verbosity"].present:
        logging.set_verbosity(logging.WARNING)


# ------------------------------------------------------------------- grouped --help for bin/

HELP_TOKENS = ("--help", "-help", "-h", "-?", "--helpshort", "-helpshort")
HELPFULL_TOKENS = ("--helpfull", "-helpfull")


def _wrap(text: str, indent: str, width: int = 100) -> str:
    import textwrap

    return textwrap.fill(" ".join(text.split()), width=width, initial_indent=indent,
                         subsequent_indent=indent)


def _describe_flag(name: str, fl) -> str:
    """`  --name (default: ...)` and the wrapped help of one absl flag."""
    flag = fl[name]
    default = flag.default_as_str if flag.default_as_str not in (None, "") else "''"
    kind = " (comma-separated list)" if isinstance(flag.value, list) else ""
    return (f"  --{name} (default: {default}){kind}\n"
            + _wrap(flag.help or "", "      "))


def format_grouped_help(usage: str, groups, fl=FLAGS) -> str:
    """The text of a grouped --help: `usage`, then each group's title and its flags.

    groups: [(title, entries)], an entry being an absl flag name, or a (label, text) pair for
    something that is not an absl flag (shown as given).
    """
    parts = [usage.strip(), ""]
    for title, entries in groups:
        parts.append(f"{title}:")
        for entry in entries:
            if isinstance(entry, str):
                parts.append(_describe_flag(entry, fl))
            else:
                label, text = entry
                parts.append(f"  {label}\n" + _wrap(text, "      "))
        parts.append("")
    parts.append("absl's own flags (--flagfile, --verbosity, ...): --helpfull")
    return "\n".join(parts) + "\n"


def own_flag_groups(fl=FLAGS):
    """One group per module that defined flags, absl's modules left out: for a bin/ script
    that defines its flags itself, its flags; titled by the defining module."""
    groups = []
    for module, module_flags in sorted(fl.flags_by_module_dict().items()):
        if module.startswith("absl."):
            continue
        names = sorted({f.name for f in module_flags})
        if names:   # a script's module is named by its path
            title = os.path.basename(module) if module.endswith(".py") else module
            groups.append((title, names))
    return groups


def parse_flags_one_line(argv, fl=FLAGS, prog: str = ""):
    """absl's parse, but a bad flag gives one line (`prog: message`) and exit status 2."""
    prog = prog or _prog(argv)
    try:
        return fl(argv)
    except flags.Error as err:
        print(f"{prog}: {err} (--help lists the flags)", file=sys.stderr)
        sys.exit(2)


def _prog(argv) -> str:
    return os.path.basename(argv[0]) if argv else "jaxdepth"


def grouped_help_parser(usage: str, groups=None, parse=None, fl=FLAGS):
    """A `flags_parser` for `absl.app.run` that gives a bin/ script a grouped --help.

    `--help` (-h, -?, --helpshort) prints `usage` and the script's own flags, grouped, with
    their help text, to stdout and exits 0; `--helpfull` adds absl's flags (absl's full
    listing) and exits 0. Any other command line is parsed by `parse(argv)` (default: absl's
    parse, a bad flag giving one line and exit status 2).

    groups: [(title, [flag name | (label, text)])] or a callable returning that (called at
    --help time); default `own_flag_groups` (the flags of every non-absl module, by module).

    Use in a bin/ script:  ``app.run(main, flags_parser=grouped_help_parser(__doc__))``.
    """
    def parser(argv):
        args = list(argv[1:])
        if "--" in args:
            args = args[:args.index("--")]
        if any(a in HELPFULL_TOKENS for a in args):
            sys.stdout.write(usage.strip() + "\n\n" + fl.get_help() + "\n")
            sys.exit(0)
        if any(a in HELP_TOKENS for a in args):
            chosen = groups() if callable(groups) else groups
            sys.stdout.write(format_grouped_help(usage, chosen or own_flag_groups(fl), fl))
            sys.exit(0)
        return parse(argv) if parse else parse_flags_one_line(argv, fl)

    return parser
