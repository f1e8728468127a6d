r"""Write a synthetic dataset: driving scenes in the KITTI raw layout (images, calibration,
velodyne, oxts, exact depth, material ids, Monodepth2 split files), or indoor rooms in the
ScanNet SensReader export layout (colour, depth in mm, poses, intrinsics, GT mesh, scene lists).

    python bin/make_synthetic.py --out data/synthetic_kitti --kind driving \
        --num_sequences 6 --frames 40 --width 640 --height 192 --seed 0 [--jpg] [--right_camera]
    python bin/make_synthetic.py --out data/synthetic_scannet --kind indoor \
        [--num_sequences 6 --frames 120 --width 384 --height 256 --val_sequences 2] \
        [--room_style ambiguous]

`--kind scannet` is the same as `--kind indoor`. For indoor data, unset --num_sequences,
--frames, --width, --height and --val_sequences take the indoor defaults shown above.
"""
from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.tools import (INDOOR_DEFAULTS, MakeSyntheticFlags,
                                   make_synthetic_from_flags)
from jaxdepth.data.synthetic import driving as synthetic
from jaxdepth.data.synthetic import indoor as synthetic_scannet

flags.define_flags(MakeSyntheticFlags)


def main(argv):
    del argv
    opts = make_synthetic_from_flags()
    if opts.indoor:
        settings = synthetic_scannet.manifest_settings(
            **{k: getattr(opts, k) for k in INDOOR_DEFAULTS}, seed=opts.seed,
            room_style=opts.room_style)
        synthetic.prepare_output_dir(opts.out, "indoor", settings, opts.overwrite)
        synthetic.write_manifest(opts.out, "indoor", settings, complete=False)
        style = "" if opts.room_style == "plain" else f"{opts.room_style} "
        print(f"generating {opts.num_sequences} {style}rooms x {opts.frames} frames at "
              f"{opts.width}x{opts.height} in {opts.out} ...", flush=True)
        summary = synthetic_scannet.write_indoor_dataset(
            opts.out, num_scenes=opts.num_sequences, frames_per_scene=opts.frames,
            width=opts.width, height=opts.height, seed=opts.seed,
            val_scenes=opts.val_sequences, room_style=opts.room_style,
            progress=opts.progress)
        synthetic.write_manifest(opts.out, "indoor", settings, complete=True)
        print(f"wrote {len(summary['scenes'])} rooms x {opts.frames} frames to "
              f"{summary['out_dir']}; scene lists {summary['splits']}; "
              f"{summary['seconds_per_frame']:.3f} s per rendered frame")
        return
    print("generating " + synthetic.describe_driving_dataset(
        opts.num_sequences, opts.frames, opts.width, opts.height, opts.jpg,
        opts.right_camera) + f" in {opts.out} ...", flush=True)
    summary = synthetic.write_driving_dataset(
        opts.out, num_sequences=opts.num_sequences, frames_per_sequence=opts.frames,
        width=opts.width, height=opts.height, seed=opts.seed, jpg=opts.jpg,
        right_camera=opts.right_camera, val_sequences=opts.val_sequences,
        test_sequences=opts.test_sequences, progress=opts.progress, overwrite=opts.overwrite)
    print(f"wrote {summary['frames']} frames to {summary['out_dir']}; split lines "
          f"{summary['counts']}; {summary['seconds_per_frame']:.3f} s per rendered frame, "
          f"{summary['seconds_per_scan']:.3f} s per velodyne scan")


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
