"""Convert PyTorch weights into jaxdepth variables (.npz, loaded by models.convert.load_variables).

  python bin/convert_weights.py --input resnet18-f37072fd.pth --output weights/resnet18.npz
  python bin/convert_weights.py --input mono_640x192/ --output weights/mono_640x192/
  python bin/convert_weights.py --input resnet18.pth --num_input_images 2 --output pose_enc.npz

--input: a torchvision ResNet state dict (.pth / .pt), a Monodepth2 model folder
(encoder.pth, depth.pth, pose_encoder.pth, pose.pth), or any of these saved as .npz.
PyTorch is needed only for .pth / .pt files (loaded with weights_only=True).
"""
from absl import app

from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.tools import ConvertWeightsFlags
from jaxdepth.models import convert

flags.define_flags(ConvertWeightsFlags)


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    opts = flags.from_flags(ConvertWeightsFlags)
    cli.check_writable(opts.output, "output", is_dir=not opts.output.endswith(".npz"))
    # a garbage, truncated or pickled-object file is a DataError naming it (one line, exit 2)
    written = convert.convert_checkpoint(opts.input, opts.output, opts.resnet_layers,
                                         opts.num_input_images)
    for path in written:
        print(f"wrote {path}")


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError, ImportError))
