"""bin/train.py's command line: Monodepth2's training flags translated into jaxdepth's (or
refused with one line naming the equivalent), the grouped --help, --dry_run.

`MONODEPTH2_FLAGS` is the one table of Monodepth2's options.py; README "Monodepth2 flags" is
generated from it (`monodepth2_flags_markdown`). Translation happens before absl parses, so
`--log_dir` never reaches absl's own flag of that name.
"""
from __future__ import annotations

import dataclasses
import os
import re
import sys
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

from absl import flags

from jaxdepth.config.errors import ConfigError
from jaxdepth.config.flags import (FLAGS, _SECTIONS, _prog, config_from_flags, define_flags,
                                   effective_flags, grouped_help_parser, own_flag_groups,
                                   parse_flags_one_line)
from jaxdepth.config.tools import TrainCommandFlags


class Monodepth2FlagError(ConfigError):
    """A Monodepth2 flag that jaxdepth cannot honour with the same meaning; names the flag
    and the jaxdepth equivalent."""


class Monodepth2Flag(NamedTuple):
    """One option of Monodepth2's options.py and what bin/train.py makes of it.

    kind: same (a jaxdepth flag of that name and meaning) | map (translated, before absl
    parses, into the jaxdepth flags in `jaxdepth`) | refuse (stops with `note`, which names
    what to do instead; a store_true flag given as false is accepted, it changes nothing) |
    evaluate (an evaluation option: stops, pointing at bin/evaluate.py).
    value: what follows it on Monodepth2's command line: bool (store_true), one (one value),
    list (nargs='+', space-separated values).
    """

    name: str
    kind: str
    value: str
    jaxdepth: str
    note: str = ""


_M = Monodepth2Flag
MONODEPTH2_LOG_DIR = "~/tmp"      # Monodepth2's default --log_dir (os.path.expanduser("~")/tmp)
MONODEPTH2_MODEL_NAME = "mdp"     # Monodepth2's default --model_name
MONODEPTH2_PARTS = ("encoder", "depth", "pose_encoder", "pose")
# The alias table: every option of Monodepth2's options.py (README "Monodepth2 flags" is
# generated from it by `monodepth2_flags_markdown`).
MONODEPTH2_FLAGS = (
    _M("data_path", "same", "one", "--data_path"),
    _M("log_dir", "map", "one", "--run_dir=<log_dir>/<model_name>",
       "with --model_name; Monodepth2's defaults ~/tmp and mdp fill in the one not given "
       "(absl's own --log_dir, a log-file folder, is not used by bin/train.py)"),
    _M("model_name", "map", "one", "--run_dir=<log_dir>/<model_name>", "see --log_dir"),
    _M("split", "same", "one", "--split", "eigen_zhou, eigen_full, odom (with --dataset "
       "kitti_odom) and benchmark are shipped in splits/"),
    _M("num_layers", "same", "one", "--num_layers", "the depth encoder (18, 34, 50); "
       "Monodepth2's separate_resnet pose encoder uses it too, jaxdepth's --pose_num_layers "
       "(default 18) is its own flag: bin/train.py says so when the two differ"),
    _M("dataset", "same", "one", "--dataset", "kitti, kitti_odom (the ones Monodepth2's "
       "trainer accepts)"),
    _M("png", "map", "bool", "--img_ext=.png", "without it: .jpg, as in Monodepth2"),
    _M("height", "same", "one", "--height"),
    _M("width", "same", "one", "--width"),
    _M("disparity_smoothness", "same", "one", "--disparity_smoothness"),
    _M("scales", "same", "list", "--scales", "space- or comma-separated"),
    _M("min_depth", "same", "one", "--min_depth"),
    _M("max_depth", "same", "one", "--max_depth"),
    _M("use_stereo", "refuse", "bool", "",
       "stereo (S, MS) training is not in jaxdepth: leave --use_stereo out to train monocular "
       "(M) models"),
    _M("frame_ids", "same", "list", "--frame_ids", "space- or comma-separated, target first"),
    _M("batch_size", "same", "one", "--batch_size", "the global batch over all devices"),
    _M("learning_rate", "same", "one", "--learning_rate"),
    _M("num_epochs", "same", "one", "--num_epochs"),
    _M("scheduler_step_size", "same", "one", "--scheduler_step_size",
       "the rate decays after exactly this many epochs, as on PyTorch 0.4.1 (the paper); "
       "Monodepth2's code on PyTorch >= 1.1 decays one epoch earlier"),
    _M("v1_multiscale", "refuse", "bool", "",
       "not in jaxdepth: every scale's loss is computed at full resolution (Monodepth2's "
       "default); leave --v1_multiscale out"),
    _M("avg_reprojection", "refuse", "bool", "",
       "not in jaxdepth: the per-pixel minimum over the sources (Monodepth2's default) is "
       "used; leave --avg_reprojection out"),
    _M("disable_automasking", "map", "bool", "--automask=false",
       "no identity (unwarped source) errors in the per-pixel minimum, as in Monodepth2"),
    _M("predictive_mask", "refuse", "bool", "",
       "not in jaxdepth: static pixels are masked by the automask (--automask); leave "
       "--predictive_mask out"),
    _M("no_ssim", "map", "bool", "--ssim_alpha=0", "L1 only, as in Monodepth2"),
    _M("weights_init", "map", "one", "--weights_init=pretrained | scratch",
       "pretrained: weights/resnet<num_layers>_imagenet.npz, converted once from torchvision's "
       "ImageNet ResNet by bin/convert_weights.py (nothing is downloaded); scratch: "
       "--weights_init= (jaxdepth's default when the flag is not given)"),
    _M("pose_model_input", "map", "one", "(pairs)",
       "pairs is what jaxdepth does; all (every frame at once) is not in jaxdepth"),
    _M("pose_model_type", "map", "one", "--pose_num_layers",
       "separate_resnet: --pose_num_layers=<num_layers>; posecnn: --pose_num_layers=0; "
       "shared (pose from the depth encoder) is not in jaxdepth"),
    _M("no_cuda", "map", "bool", "JAX_PLATFORMS=cpu", "runs on the CPU"),
    _M("num_workers", "map", "one", "--num_threads", "jaxdepth's loader uses threads"),
    _M("load_weights_folder", "map", "one", "--weights_init=<folder>",
       "a folder of encoder / depth / pose_encoder / pose .npz written by bin/convert_weights.py; "
       "a folder of Monodepth2 .pth files: convert it first (python bin/convert_weights.py "
       "--input FOLDER --output FOLDER_npz); the Adam state starts fresh"),
    _M("models_to_load", "map", "list", "(all four)",
       "jaxdepth initialises all four networks from the folder; a subset stops with an error"),
    _M("log_frequency", "refuse", "one", "--log_every, --image_every",
       "Monodepth2 logs every N steps for the first 2000 steps, then every 2000; jaxdepth logs "
       "at fixed intervals: use --log_every=N (scalars) and --image_every=N (images)"),
    _M("save_frequency", "refuse", "one", "--checkpoint_every",
       "jaxdepth checkpoints every --checkpoint_every steps (not epochs) and keeps the "
       "--keep_checkpoints latest"),
) + tuple(_M(name, "evaluate", value, "bin/evaluate.py") for name, value in (
    ("eval_stereo", "bool"), ("eval_mono", "bool"), ("disable_median_scaling", "bool"),
    ("pred_depth_scale_factor", "one"), ("ext_disp_to_eval", "one"), ("eval_split", "one"),
    ("save_pred_disps", "bool"), ("no_eval", "bool"), ("eval_eigen_to_benchmark", "bool"),
    ("eval_out_dir", "one"), ("post_process", "bool")))
_BY_NAME = {m.name: m for m in MONODEPTH2_FLAGS}


def _own_flags() -> Dict[str, object]:
    """{flag name: Config default} of every jaxdepth training flag."""
    return {f.name: f.default for _, cls in _SECTIONS for f in dataclasses.fields(cls)}


def _parse_bool(name: str, text: str) -> bool:
    if text.lower() in ("true", "1", "yes"):
        return True
    if text.lower() in ("false", "0", "no"):
        return False
    raise Monodepth2FlagError(f"--{name}={text}: expected true or false")


def _take(entry: Monodepth2Flag, argv, i: int, inline: Optional[str], ints: bool = False):
    """The value of argv[i] (a flag) and the index after it: Monodepth2's argparse forms
    `--flag`, `--flag value`, `--flag v1 v2 ...` (nargs='+'), and absl's `--flag=value`."""
    i += 1
    if entry.value == "bool":
        return (True if inline is None else _parse_bool(entry.name, inline)), i
    if entry.value == "one":
        if inline is not None:
            return inline, i
        if i >= len(argv):
            raise Monodepth2FlagError(f"--{entry.name}: needs a value")
        return argv[i], i + 1
    values = [v for v in (inline or "").split(",") if v]
    item = re.compile(r"^-?\d+$") if ints else re.compile(r"^[^-].*")
    while i < len(argv) and item.match(argv[i]):
        values += [v for v in argv[i].split(",") if v]
        i += 1
    if not values:
        raise Monodepth2FlagError(f"--{entry.name}: needs at least one value")
    return values, i


def _weights_folder(folder: str) -> str:
    """--load_weights_folder: a converted folder is --weights_init; .pth files need converting."""
    npz = [p for p in MONODEPTH2_PARTS if os.path.isfile(os.path.join(folder, p + ".npz"))]
    if len(npz) == len(MONODEPTH2_PARTS):
        return folder
    if any(os.path.isfile(os.path.join(folder, p + ext)) for p in MONODEPTH2_PARTS
           for ext in (".pth", ".pt")):
        out = os.path.normpath(folder) + "_npz"
        raise Monodepth2FlagError(
            f"--load_weights_folder={folder}: training starts from converted weights: run "
            f"`python bin/convert_weights.py --input {folder} --output {out}` once, then pass "
            f"--weights_init={out}")
    raise Monodepth2FlagError(
        f"--load_weights_folder={folder}: no {', '.join(p + '.npz' for p in MONODEPTH2_PARTS)} "
        "(bin/convert_weights.py writes them from a Monodepth2 weights folder)")


class _Translation:
    """State of one command-line translation (values that combine or resolve later)."""

    def __init__(self):
        self.log_dir = self.model_name = self.weights_folder = self.models_to_load = None
        self.pose_from_num_layers = False
        self.used = []            # the Monodepth2-only flags given

    def run_dir(self) -> str:
        return os.path.expanduser(os.path.join(self.log_dir or MONODEPTH2_LOG_DIR,
                                               self.model_name or MONODEPTH2_MODEL_NAME))


def _translate_one(entry: Monodepth2Flag, value, state: _Translation) -> List[str]:
    """jaxdepth flags for one Monodepth2 flag (or Monodepth2FlagError)."""
    name = entry.name
    if entry.kind == "evaluate":
        raise Monodepth2FlagError(
            f"--{name} is an evaluation flag: bin/train.py does not evaluate; after training "
            f"run `python bin/evaluate.py --checkpoint <run_dir> --{name} ...` (see its --help)")
    if entry.kind == "refuse":
        if entry.value == "bool" and value is False:
            return []
        shown = f"--{name}" if entry.value == "bool" else f"--{name}={value}"
        raise Monodepth2FlagError(f"{shown}: {entry.note}")
    state.used.append(name)
    if name in ("log_dir", "model_name"):
        setattr(state, name, value)
        return [f"--run_dir={state.run_dir()}"]
    if name == "png":
        return [f"--img_ext={'.png' if value else '.jpg'}"]
    if name == "no_ssim":
        return [f"--ssim_alpha={0.0 if value else 0.85}"]
    if name == "disable_automasking":
        return [f"--automask={'false' if value else 'true'}"]
    if name == "no_cuda":
        if value:   # read by jax when it starts its backends (after flag parsing)
            os.environ["JAX_PLATFORMS"] = "cpu"
            if "jax" in sys.modules:
                sys.modules["jax"].config.update("jax_platforms", "cpu")
        return []
    if name == "num_workers":
        return [f"--num_threads={value}"]
    if name == "pose_model_input":
        if value == "pairs":
            return []
        raise Monodepth2FlagError(f"--pose_model_input={value}: jaxdepth predicts each pose "
                                  "from a frame pair (pairs); 'all' is not in jaxdepth")
    if name == "pose_model_type":
        state.pose_from_num_layers = value == "separate_resnet"
        if value in ("separate_resnet", "posecnn"):
            return ["--pose_num_layers=0"] if value == "posecnn" else []
        raise Monodepth2FlagError(
            f"--pose_model_type={value}: jaxdepth has separate_resnet (--pose_num_layers=18, "
            "34, 50) and posecnn (--pose_num_layers=0); the shared encoder is not in jaxdepth")
    if name == "load_weights_folder":
        state.weights_folder = value
        return [f"--weights_init={_weights_folder(value)}"]
    if name == "models_to_load":
        state.models_to_load = value
        return []
    raise AssertionError(f"no translation for --{name}")   # a table entry without a rule


def translate_monodepth2_argv(argv: Sequence[str], fl=FLAGS) -> Tuple[List[str], _Translation]:
    """Monodepth2's command-line forms -> jaxdepth flags, in place and in order (so the
    later of two settings still wins, as with absl): its flags (`MONODEPTH2_FLAGS`) become
    jaxdepth's or stop with Monodepth2FlagError; space-separated values of list flags
    (`--scales 0 1 2 3`, `--frame_ids 0 -1 1`) become comma-separated. Flagfiles must already
    be expanded. Returns (argv for absl, the translation state for `finish_monodepth2_flags`).
    """
    own = _own_flags()
    lists = {n for n, d in own.items() if isinstance(d, tuple)}
    flag_re = re.compile(r"^--?([A-Za-z0-9_]+)(?:=(.*))?$", re.S)
    out, state, i = [argv[0]], _Translation(), 1
    while i < len(argv):
        tok = argv[i]
        if tok == "--":
            out += argv[i:]
            break
        m = flag_re.match(tok)
        if not m:
            out.append(tok)
            i += 1
            continue
        name, inline = m.group(1), m.group(2)
        entry = _BY_NAME.get(name)
        if name in lists:
            values, i = _take(_M(name, "same", "list", ""), argv, i, inline, ints=True)
            out.append(f"--{name}={','.join(values)}")
        elif entry is not None and name not in own:
            value, i = _take(entry, argv, i, inline)
            out += _translate_one(entry, value, state)
        else:   # a jaxdepth (or absl, or unknown) flag: as it is, with its value
            out.append(tok)
            i += 1
            if (inline is None and name in fl and not fl[name].boolean and i < len(argv)):
                out.append(argv[i])
                i += 1
            if name == "pose_num_layers":
                state.pose_from_num_layers = False
    if state.models_to_load is not None and state.weights_folder is not None and \
            sorted(state.models_to_load) != sorted(MONODEPTH2_PARTS):
        raise Monodepth2FlagError(
            f"--models_to_load {' '.join(state.models_to_load)}: jaxdepth initialises all four "
            f"networks ({' '.join(MONODEPTH2_PARTS)}) from --load_weights_folder; leave "
            "--models_to_load out, or pass --weights_init=FILE.npz for the ImageNet encoders only")
    return out, state


def finish_monodepth2_flags(state: _Translation, fl=FLAGS, given=frozenset()) -> List[str]:
    """After absl parsed: the settings that depend on final values (--pose_model_type
    separate_resnet, --weights_init pretrained | scratch). Returns notes for the user.

    given: the flag names on the command line itself (not from flagfiles)."""
    notes = []
    if state.pose_from_num_layers:
        fl["pose_num_layers"].value = fl["num_layers"].value
    init = fl["weights_init"].value
    if init == "scratch":
        fl["weights_init"].value = ""
    elif init == "pretrained":
        path = os.path.join("weights", f"resnet{fl['num_layers'].value}_imagenet.npz")
        if not os.path.isfile(path):
            raise Monodepth2FlagError(
                f"--weights_init=pretrained: jaxdepth downloads nothing and {path} is not there: "
                f"convert torchvision's ImageNet ResNet-{fl['num_layers'].value} once with "
                f"`python bin/convert_weights.py --input resnet{fl['num_layers'].value}-<hash>.pth "
                f"--output {path}`, or pass --weights_init=scratch")
        fl["weights_init"].value = path
    if (fl["num_layers"].value != fl["pose_num_layers"].value and "num_layers" in given
            and not {"pose_num_layers", "pose_model_type"} & given):
        notes.append(f"--num_layers={fl['num_layers'].value} sets the depth encoder; the pose "
                     f"encoder stays ResNet-{fl['pose_num_layers'].value} (Monodepth2 uses "
                     f"--num_layers for both: add --pose_num_layers={fl['num_layers'].value})")
    if state.used and not fl["weights_init"].present:
        notes.append("jaxdepth's default is --weights_init= (from scratch); Monodepth2's is "
                     "pretrained: add --weights_init=pretrained for ImageNet encoders")
    return notes


def parse_train_argv(argv: Sequence[str], fl=FLAGS) -> List[str]:
    """bin/train.py's parse: flagfiles expanded, Monodepth2's flags translated
    (`translate_monodepth2_argv`), absl's parse, the late settings (`finish_monodepth2_flags`).
    Bad flags give one line `train.py: ...` and exit status 2; notes go to stderr."""
    prog = _prog(argv)
    try:
        expanded = [argv[0]] + fl.read_flags_from_files(list(argv[1:]), force_gnu=True)
        translated, state = translate_monodepth2_argv(expanded, fl)
    except (flags.Error, ConfigError) as err:
        print(f"{prog}: {str(err).replace('ERROR:: ', '')}", file=sys.stderr)
        sys.exit(2)
    rest = parse_flags_one_line(translated, fl, prog)
    try:
        given = {m.group(1) for a in argv[1:] if (m := re.match(r"^--?([A-Za-z0-9_]+)", a))}
        notes = finish_monodepth2_flags(state, fl, given)
    except ConfigError as err:
        print(f"{prog}: {err}", file=sys.stderr)
        sys.exit(2)
    for note in notes:
        print(f"{prog}: note: {note}", file=sys.stderr)
    if "dry_run" in fl and fl["dry_run"].value:
        try:
            config_from_flags(fl)
        except ConfigError as err:
            print(f"{prog}: {err}", file=sys.stderr)
            sys.exit(2)
        sys.stdout.write(effective_flags(fl))
        sys.exit(0)
    return rest


_SECTION_TITLES = {
    "data": "data: dataset, splits, image size, augmentation",
    "model": "model: networks, pretrained weights, disparity range",
    "loss": "loss: method and photometric objective",
    "optim": "optim: batch, learning rate, schedule",
    "run": "run: run directory, logging, checkpoints, multi-host",
    "vdn": "vdn: VDN and the uncertainty baselines (--method vdn | photometric_uncertainty | "
           "discrete | self_teaching)",
    "planes": "planes: plane fitting (--method planes)",
    "scale": "scale: metric scale from velocity or GPS",
    "multiframe": "multiframe: ManyDepth's cost volume (--method manydepth)",
}


def train_flag_groups():
    """bin/train.py's --help groups: one per `Config` section, then Monodepth2's flags."""
    groups = [(_SECTION_TITLES.get(section, section), [f.name for f in dataclasses.fields(cls)])
              for section, cls in _SECTIONS]
    same = [m for m in MONODEPTH2_FLAGS if m.kind == "same"]
    rest = [m for m in MONODEPTH2_FLAGS if m.kind in ("map", "refuse")]
    evaluate = [m for m in MONODEPTH2_FLAGS if m.kind == "evaluate"]
    entries = [("same name and meaning", ", ".join(f"--{m.name}" for m in same))]
    for m in rest:
        target = f"-> {m.jaxdepth}" if m.kind == "map" else "stops"
        entries.append((f"--{m.name} {target}", m.note))
    entries.append(("evaluation flags, stop (use bin/evaluate.py)",
                    ", ".join(f"--{m.name}" for m in evaluate)))
    groups.append(("Monodepth2's flags (translated before parsing; README 'Monodepth2 flags')",
                   entries))
    own = set(_own_flags())
    other = sorted(name for _, names in own_flag_groups() for name in names if name not in own)
    if other:
        groups.append(("other", other))
    return groups


def train_flags_parser(usage: str):
    """bin/train.py's `flags_parser`: grouped --help (`grouped_help_parser`) over
    `parse_train_argv`."""
    define_flags(TrainCommandFlags)   # --dry_run: not a Config field, not in flags.txt
    if "log_dir" in FLAGS:   # absl's flag; bin/train.py gives --log_dir Monodepth2's meaning
        FLAGS["log_dir"].help = ("bin/train.py reads --log_dir as Monodepth2 does (run "
                                 "directory <log_dir>/<model_name>), not as absl's log folder")
    return grouped_help_parser(usage, groups=train_flag_groups, parse=parse_train_argv)


def monodepth2_flags_markdown() -> str:
    """README's "Monodepth2 flags" table, generated from `MONODEPTH2_FLAGS`."""
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    rows = ["| Monodepth2 | bin/train.py | notes |", "|---|---|---|"]
    for m in MONODEPTH2_FLAGS:
        note = m.note
        if m.kind == "same":
            target = "same"
        elif m.kind == "map":
            target = f"`{m.jaxdepth}`"
        elif m.kind == "refuse":
            target = "stops with a message" + (f" (`{m.jaxdepth}`)" if m.jaxdepth else "")
        else:
            target = "stops: use `bin/evaluate.py`"
            note = "an evaluation option (bin/evaluate.py)"
        rows.append(f"| `--{m.name}` | {cell(target)} | {cell(note)} |")
    return "\n".join(rows) + "\n"
