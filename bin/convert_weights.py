"""Convert PyTorch weights into jaxdepth variables (.npz, loaded by models.convert.load_variables).

  python bin/convert_weights.py --input resnet18-f37072fd.pth --output weights/resnet18.npz
  python bin/convert_weights.py --input mono_640x192/ --output weights/mono_640x192/
  python bin/convert_weights.py --input resnet18.pth --num_input_images 2 --output pose_enc.npz

--input: a torchvision ResNet state dict (.pth / .pt), a Monodepth2 model folder
(encoder.pth, depth.pth, pose_encoder.pth, pose.pth), or any of these saved as .npz.
PyTorch is needed only for .pth / .pt files (loaded with weights_only=True).
"""
from absl import app, flags

from jaxdepth import cli
from jaxdepth.models import convert

_INPUT = flags.DEFINE_string("input", None, "checkpoint file (.pth/.pt/.npz) or model folder")
_OUTPUT = flags.DEFINE_string("output", None, "output .npz file, or folder for one per part")
_NUM_LAYERS = flags.DEFINE_enum("num_layers", None, ["18", "34", "50", "101", "152"],
                                "ResNet depth; default: read from the weights (checked if set)")
_NUM_INPUT_IMAGES = flags.DEFINE_integer(
    "num_input_images", None, "frames stacked at the ResNet input; from a 3-channel conv1, "
    "e.g. 2 builds Monodepth2's pose encoder (tiled, averaged); default: as stored",
    lower_bound=1)
flags.mark_flags_as_required(["input", "output"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    num_layers = int(_NUM_LAYERS.value) if _NUM_LAYERS.value else None
    cli.check_writable(_OUTPUT.value, "output", is_dir=not _OUTPUT.value.endswith(".npz"))
    # a garbage, truncated or pickled-object file is a DataError naming it (one line, exit 2)
    written = convert.convert_checkpoint(_INPUT.value, _OUTPUT.value, num_layers,
                                         _NUM_INPUT_IMAGES.value)
    for path in written:
        print(f"wrote {path}")


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError, ImportError))
