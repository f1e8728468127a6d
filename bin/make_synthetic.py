"""Write a synthetic dataset in the KITTI raw layout (images, calibration, velodyne, oxts,
exact depth, material ids, Monodepth2 split files).

    python bin/make_synthetic.py --out data/synthetic_kitti --kind driving \
        --num_sequences 6 --frames 40 --width 640 --height 192 --seed 0 [--jpg] [--right_camera]
"""
from absl import app, flags

from jaxdepth.data import synthetic

FLAGS = flags.FLAGS
flags.DEFINE_string("out", None, "Output directory (the KITTI raw root).", required=True)
flags.DEFINE_enum("kind", "driving", ["driving"], "Scene generator.")
flags.DEFINE_integer("num_sequences", 6, "Number of drives.")
flags.DEFINE_integer("frames", 40, "Frames per drive (10 fps).")
flags.DEFINE_integer("width", 640, "Image width in pixels.")
flags.DEFINE_integer("height", 192, "Image height in pixels.")
flags.DEFINE_integer("seed", 0, "Seed; the same seed writes byte-identical files.")
flags.DEFINE_bool("jpg", False, "Write JPEG (quality 92, 4:2:0) instead of PNG images.")
flags.DEFINE_bool("right_camera", False, "Also render image_03 (0.54 m stereo baseline).")
flags.DEFINE_integer("val_sequences", 1, "Drives held out for validation.")
flags.DEFINE_integer("test_sequences", 1, "Drives held out for testing.")
flags.DEFINE_bool("progress", True, "Show a progress bar.")


def main(argv):
    del argv
    summary = synthetic.write_driving_dataset(
        FLAGS.out, num_sequences=FLAGS.num_sequences, frames_per_sequence=FLAGS.frames,
        width=FLAGS.width, height=FLAGS.height, seed=FLAGS.seed, jpg=FLAGS.jpg,
        right_camera=FLAGS.right_camera, val_sequences=FLAGS.val_sequences,
        test_sequences=FLAGS.test_sequences, progress=FLAGS.progress)
    print(f"wrote {summary['frames']} frames to {summary['out_dir']}; split lines "
          f"{summary['counts']}; {summary['seconds_per_frame']:.3f} s per rendered frame, "
          f"{summary['seconds_per_scan']:.3f} s per velodyne scan")


if __name__ == "__main__":
    app.run(main)
