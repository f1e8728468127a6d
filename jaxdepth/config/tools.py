"""The flags of jaxdepth's command-line tools other than training's `Config`: one dataclass of
`setting` fields per bin/ script, which the script defines with `define_flags(X)` and reads
with `from_flags(X)` (or the reader below, where unset flags mean something).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

from jaxdepth.config.errors import ConfigError
from jaxdepth.config.fields import setting
from jaxdepth.config.flags import FLAGS, from_flags
from jaxdepth.config.sections import ROOM_STYLES
from jaxdepth.data import superpixels as sp


@dataclass(frozen=True)
class TrainCommandFlags:
    """bin/train.py's flags besides the `Config` fields (never written into flags.txt)."""
    dry_run: bool = setting(
        False, "parse and check the flags (Monodepth2's translated), print the effective "
        "flags as a flagfile (what <run_dir>/flags.txt would hold) and exit without training")


@dataclass(frozen=True)
class MakeSyntheticFlags:
    """bin/make_synthetic.py: the synthetic driving or indoor dataset to write."""
    out: Optional[str] = setting(None, "Output directory (the KITTI raw / ScanNet root).",
                                 required=True)
    kind: str = setting("driving", "Scene generator.", choices=("driving", "indoor", "scannet"))
    num_sequences: int = setting(6, "Number of drives (indoor: rooms).")
    frames: int = setting(40, "Frames per drive (10 fps; indoor default 120).")
    width: int = setting(640, "Image width in pixels (indoor default 384).")
    height: int = setting(192, "Image height in pixels (indoor default 256).")
    seed: int = setting(0, "Seed; the same seed writes byte-identical files.")
    jpg: bool = setting(False, "Write JPEG (quality 92, 4:2:0) instead of PNG images.")
    right_camera: bool = setting(False, "Also render image_03 (0.54 m stereo baseline).")
    val_sequences: int = setting(1, "Drives (indoor: rooms, default 2) held out for "
                                 "validation.")
    test_sequences: int = setting(1, "Drives held out for testing (driving only).")
    room_style: str = setting("plain", "Indoor rooms: plain, or ambiguous (adds blank "
                              "structure that is not a planar continuation of its "
                              "surroundings: door recesses, boxes of the wall's colour, "
                              "pillars, dark corners).", choices=ROOM_STYLES)
    progress: bool = setting(True, "Show a progress bar.")
    overwrite: bool = setting(False, "Replace a synthetic dataset with other settings in --out "
                              "(a folder holding anything else is always refused).")

    @property
    def indoor(self) -> bool:
        """--kind indoor, or its alias scannet."""
        return self.kind in ("indoor", "scannet")


# --kind indoor: the values of the size flags not given on the command line
INDOOR_DEFAULTS = {"num_sequences": 6, "frames": 120, "width": 384, "height": 256,
                   "val_sequences": 2}


def make_synthetic_from_flags(fl=FLAGS) -> MakeSyntheticFlags:
    """bin/make_synthetic.py's parsed flags; for indoor data the size flags left unset take
    `INDOOR_DEFAULTS` (their flag defaults are the driving data's)."""
    opts = from_flags(MakeSyntheticFlags, fl)
    if not opts.indoor:
        if opts.room_style != "plain":
            raise ConfigError(f"--room_style={opts.room_style}: a style of the indoor rooms "
                              f"(--kind indoor), not of --kind {opts.kind}")
        return opts
    return dataclasses.replace(opts, **{name: value for name, value in INDOOR_DEFAULTS.items()
                                        if not fl[name].present})


@dataclass(frozen=True)
class PrecomputeSuperpixelsFlags:
    """bin/precompute_superpixels.py: the images (a split) and the superpixel parameters."""
    data_path: Optional[str] = setting(None, "root of the KITTI raw tree (or synthetic data)",
                                       required=True)
    split: str = setting("", "split name: splits/<name>/*_files.txt (data_path or repo), "
                         "or <data_path>/splits/<name>_files.txt")
    split_file: tuple = setting((), "split file(s), instead of --split", multi=True)
    method: str = setting("felzenszwalb", "superpixel algorithm", choices=sp.METHODS)
    scale: float = setting(120.0, "Felzenszwalb scale")
    sigma: float = setting(0.8, "Felzenszwalb Gaussian pre-smoothing")
    min_size: int = setting(80, "Felzenszwalb minimum segment size (pixels)")
    n_segments: int = setting(100, "SLIC number of segments")
    compactness: float = setting(0.9, "SLIC compactness")
    slic_sigma: float = setting(0.8, "SLIC pre-smoothing (the paper prints 80; likely 0.8)")
    img_ext: str = setting("", "image extension (default: detected)")
    num_workers: int = setting(0, "worker processes (0 = one per CPU)")
    progress: bool = setting(True, "show a progress bar")

    def validate(self) -> PrecomputeSuperpixelsFlags:
        if bool(self.split) == bool(self.split_file):
            raise ConfigError("give exactly one of --split or --split_file")
        return self

    def superpixel_settings(self) -> sp.SuperpixelSettings:
        return sp.SuperpixelSettings(
            method=self.method, scale=self.scale, sigma=self.sigma, min_size=self.min_size,
            n_segments=self.n_segments, compactness=self.compactness,
            slic_sigma=self.slic_sigma)


@dataclass(frozen=True)
class ConvertWeightsFlags:
    """bin/convert_weights.py: the PyTorch weights to convert and where to."""
    input: Optional[str] = setting(None, "checkpoint file (.pth/.pt/.npz) or model folder",
                                   required=True)
    output: Optional[str] = setting(None, "output .npz file, or folder for one per part",
                                    required=True)
    num_layers: Optional[str] = setting(
        None, "ResNet depth; default: read from the weights (checked if set)",
        choices=("18", "34", "50", "101", "152"))
    num_input_images: Optional[int] = setting(
        None, "frames stacked at the ResNet input; from a 3-channel conv1, "
        "e.g. 2 builds Monodepth2's pose encoder (tiled, averaged); default: as stored",
        lower_bound=1)

    @property
    def resnet_layers(self) -> Optional[int]:
        """--num_layers as a number (None: read from the weights)."""
        return int(self.num_layers) if self.num_layers else None


@dataclass(frozen=True)
class DemoCoreFlags:
    """bin/demo_core.py: the stereo-warp demo's image size and disparity error."""
    downsample: int = setting(4, "integer image reduction factor")
    shift: float = setting(2.0, "pixels added to the true disparity (reduced size)")


@dataclass(frozen=True)
class ReportingFlags:
    """Every bin/ script (`jaxdepth.cli`)."""

    verbose: bool = setting(False, "on bad input, show the Python traceback as well as the "
                                   "one-line message")
