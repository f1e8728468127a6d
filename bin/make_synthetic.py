r"""Write a synthetic dataset: driving scenes in the KITTI raw layout (images, calibration,
velodyne, oxts, exact depth, material ids, Monodepth2 split files), or indoor rooms in the
ScanNet SensReader export layout (colour, depth in mm, poses, intrinsics, GT mesh, scene lists).

    python bin/make_synthetic.py --out data/synthetic_kitti --kind driving \
        --num_sequences 6 --frames 40 --width 640 --height 192 --seed 0 [--jpg] [--right_camera]
    python bin/make_synthetic.py --out data/synthetic_scannet --kind indoor \
        [--num_sequences 6 --frames 120 --width 384 --height 256 --val_sequences 2]

`--kind scannet` is the same as `--kind indoor`. For indoor data, unset --num_sequences,
--frames, --width, --height and --val_sequences take the indoor defaults shown above.
"""
from absl import flags

from jaxdepth import cli
from jaxdepth.data.synthetic import driving as synthetic

FLAGS = flags.FLAGS
flags.DEFINE_string("out", None, "Output directory (the KITTI raw / ScanNet root).",
                    required=True)
flags.DEFINE_enum("kind", "driving", ["driving", "indoor", "scannet"], "Scene generator.")
flags.DEFINE_integer("num_sequences", 6, "Number of drives (indoor: rooms).")
flags.DEFINE_integer("frames", 40, "Frames per drive (10 fps; indoor default 120).")
flags.DEFINE_integer("width", 640, "Image width in pixels (indoor default 384).")
flags.DEFINE_integer("height", 192, "Image height in pixels (indoor default 256).")
flags.DEFINE_integer("seed", 0, "Seed; the same seed writes byte-identical files.")
flags.DEFINE_bool("jpg", False, "Write JPEG (quality 92, 4:2:0) instead of PNG images.")
flags.DEFINE_bool("right_camera", False, "Also render image_03 (0.54 m stereo baseline).")
flags.DEFINE_integer("val_sequences", 1, "Drives (indoor: rooms, default 2) held out for "
                     "validation.")
flags.DEFINE_integer("test_sequences", 1, "Drives held out for testing (driving only).")
flags.DEFINE_bool("progress", True, "Show a progress bar.")
flags.DEFINE_bool("overwrite", False, "Replace a synthetic dataset with other settings in --out "
                  "(a folder holding anything else is always refused).")
INDOOR_DEFAULTS = {"num_sequences": 6, "frames": 120, "width": 384, "height": 256,
                   "val_sequences": 2}


def main(argv):
    del argv
    if FLAGS.kind in ("indoor", "scannet"):
        from jaxdepth.data.synthetic import indoor as synthetic_scannet

        v = {k: FLAGS[k].value if FLAGS[k].present else d for k, d in INDOOR_DEFAULTS.items()}
        settings = dict(v, seed=FLAGS.seed)
        synthetic.prepare_output_dir(FLAGS.out, "indoor", settings, FLAGS.overwrite)
        synthetic.write_manifest(FLAGS.out, "indoor", settings, complete=False)
        print(f"generating {v['num_sequences']} rooms x {v['frames']} frames at "
              f"{v['width']}x{v['height']} in {FLAGS.out} ...", flush=True)
        summary = synthetic_scannet.write_indoor_dataset(
            FLAGS.out, num_scenes=v["num_sequences"], frames_per_scene=v["frames"],
            width=v["width"], height=v["height"], seed=FLAGS.seed,
            val_scenes=v["val_sequences"], progress=FLAGS.progress)
        synthetic.write_manifest(FLAGS.out, "indoor", settings, complete=True)
        print(f"wrote {len(summary['scenes'])} rooms x {v['frames']} frames to "
              f"{summary['out_dir']}; scene lists {summary['splits']}; "
              f"{summary['seconds_per_frame']:.3f} s per rendered frame")
        return
    print("generating " + synthetic.describe_driving_dataset(
        FLAGS.num_sequences, FLAGS.frames, FLAGS.width, FLAGS.height, FLAGS.jpg,
        FLAGS.right_camera) + f" in {FLAGS.out} ...", flush=True)
    summary = synthetic.write_driving_dataset(
        FLAGS.out, num_sequences=FLAGS.num_sequences, frames_per_sequence=FLAGS.frames,
        width=FLAGS.width, height=FLAGS.height, seed=FLAGS.seed, jpg=FLAGS.jpg,
        right_camera=FLAGS.right_camera, val_sequences=FLAGS.val_sequences,
        test_sequences=FLAGS.test_sequences, progress=FLAGS.progress, overwrite=FLAGS.overwrite)
    print(f"wrote {summary['frames']} frames to {summary['out_dir']}; split lines "
          f"{summary['counts']}; {summary['seconds_per_frame']:.3f} s per rendered frame, "
          f"{summary['seconds_per_scan']:.3f} s per velodyne scan")


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
