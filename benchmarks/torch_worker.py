"""PyTorch Monodepth2's own training step and inference, timed on request: the PyTorch side
of benchmarks/compare_pytorch.py.

  .venv-torch/bin/python benchmarks/torch_worker.py           # serve the line protocol
  .venv-torch/bin/python benchmarks/torch_worker.py --check   # which packages are there

Line protocol (`serve`, also used by compare_pytorch.py's jaxdepth worker): one JSON object
per line on stdin, one JSON answer per line on stdout, `{"ok": true, ...}` or
`{"ok": false, "error": "..."}`. Commands:
- `{"cmd": "hello", "threads": n}` -> sets torch's threads (default 2), loads Monodepth2,
  answers versions and threads;
- `{"cmd": "setup", "name": N, "kind": "train" | "vdn" | "infer", "batch": B, "height": H,
  "width": W, "samples": S, "warmup": k}` -> builds configuration N and runs k untimed calls
  (`setup_s`, `warmup_s`);
- `{"cmd": "time", "name": N, "n": n}` -> `times_s`, n wall-clock seconds of single calls;
- `{"cmd": "peak"}` -> `gflops_best`: best of 5 fp32 2048^3 matmuls now (the machine's
  peak under the load of that moment);
- `{"cmd": "quit"}`.
Anything else a library prints goes to stderr, so stdout carries only answers.

What runs is Monodepth2 itself (PyPI `monodepth2` 1.0.0, whose top-level modules are
trainer, layers, networks, options, utils, ...), imported, never copied:
- train: `trainer.Trainer` built from its own options (`--no_cuda`, `--weights_init scratch`:
  pretrained weights would be downloaded, and step time does not depend on them; otherwise
  its defaults: ResNet-18 depth encoder, separate ResNet-18 pose encoder, frames 0 / -1 / +1,
  4 scales, Adam), then the body of `Trainer.run_epoch` on one synthetic batch:
  `process_batch`, `zero_grad`, `backward`, `model_optimizer.step()`;
- infer: its `ResnetEncoder(18)` + `DepthDecoder` in eval mode under `torch.no_grad()`;
- vdn: an APPROXIMATION of a VDN step (`make_vdn_step`): the Trainer's step with its loss run
  in a Python loop over S disparity samples.
Its trainer imports modules the step never uses: tensorboardX, IPython, a `datasets` package
the wheel does not ship, and six (for a download helper; stood in for only when missing).
`load_monodepth2` puts stand-ins for them in sys.modules and makes `Tensor.cuda()` the
identity (`compute_losses` calls it on its tie-breaking noise); `make_trainer` gives
Trainer.__init__ a synthetic file list (it builds data loaders that are never iterated) and
points its option dump at a temporary folder. Its networks and losses are untouched.

torchvision's PyPI wheels are CUDA builds; with a CPU torch their compiled ops cannot load,
and `torchvision/__init__` fails registering fake kernels for them. The ResNet that
Monodepth2 takes from `torchvision.models` is plain Python, so the worker stands in for those
two registration modules only.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.metadata
import importlib.util
import io
import json
import os
import platform
import resource
import sys
import tempfile
import time
import traceback
import types
import urllib
import warnings

THREADS = 2
FRAME_IDS = (0, -1, 1)
SCALES = (0, 1, 2, 3)
# Monodepth2's KITTI intrinsics, normalised by image width / height (its KITTIDataset.K).
KITTI_K = ((0.58, 0.0, 0.5, 0.0), (0.0, 1.92, 0.5, 0.0), (0.0, 0.0, 1.0, 0.0),
           (0.0, 0.0, 0.0, 1.0))


# ---------------------------------------------------------------- the line protocol

def protocol_streams():
    """(stdin, a private copy of stdout) for the protocol; fd 1 then points at stderr, so
    whatever a library prints (Monodepth2's Trainer prints its settings) cannot interleave
    with the answers."""
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return sys.stdin, out


def serve(handlers, inp, out):
    """Answers one JSON command per line with handlers[cmd](message) -> dict until "quit"
    or end of input. A handler's exception becomes {"ok": false, "error": ...}."""
    for line in inp:
        if not line.strip():
            continue
        try:
            msg = json.loads(line)
            cmd = msg.get("cmd")
            if cmd == "quit":
                out.write(json.dumps({"ok": True}) + "\n")
                out.flush()
                return
            if cmd not in handlers:
                raise KeyError(f"unknown command {cmd!r} (known: {sorted(handlers)})")
            answer = {"ok": True, **handlers[cmd](msg)}
        except Exception as e:  # reported to the caller, who decides
            traceback.print_exc(file=sys.stderr)
            answer = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        out.write(json.dumps(answer) + "\n")
        out.flush()


def timed(call, n):
    """Wall-clock seconds of n single calls."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return times


def peak_rss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


# ---------------------------------------------------------------- Monodepth2

class _NoWriter:
    """Stand-in for tensorboardX's SummaryWriter: the step never logs."""

    def __init__(self, *args, **kwargs):
        pass

    def add_scalar(self, *args, **kwargs):
        pass

    def add_image(self, *args, **kwargs):
        pass


class _NoDataset:
    """Stand-in for Monodepth2's KITTI datasets: as long as its file list, so Trainer.__init__
    can build its data loaders, which the worker never iterates."""

    def __init__(self, data_path, filenames, *args, **kwargs):
        self.filenames = filenames

    def __len__(self):
        return len(self.filenames)


def _module(name, **attrs):
    mod = types.ModuleType(name)
    mod.__dict__.update(attrs)
    return mod


def load_monodepth2():
    """Monodepth2's trainer, options and networks modules (module docstring: the stand-ins)."""
    import torch

    sys.modules.update({
        "tensorboardX": _module("tensorboardX", SummaryWriter=_NoWriter),
        "IPython": _module("IPython", embed=lambda *a, **k: None),
        "datasets": _module("datasets", KITTIRAWDataset=_NoDataset, KITTIOdomDataset=_NoDataset),
        "torchvision._meta_registrations": _module("torchvision._meta_registrations"),
        "torchvision._autograd_registrations": _module("torchvision._autograd_registrations"),
    })
    if importlib.util.find_spec("six") is None:
        moves = _module("six.moves", urllib=urllib)
        sys.modules.update({"six": _module("six", moves=moves), "six.moves": moves})
    torch.Tensor.cuda = lambda self, *args, **kwargs: self
    return types.SimpleNamespace(trainer=importlib.import_module("trainer"),
                                 options=importlib.import_module("options"),
                                 networks=importlib.import_module("networks"))


def make_trainer(md2, batch, height, width, log_dir):
    """Monodepth2's Trainer for this batch size and image size (its meshgrids are per batch
    size), in train mode, without data."""
    opts = md2.options.MonodepthOptions().parser.parse_args([
        "--height", str(height), "--width", str(width), "--batch_size", str(batch),
        "--no_cuda", "--weights_init", "scratch", "--num_workers", "0",
        "--log_dir", log_dir, "--model_name", f"b{batch}_{height}x{width}"])
    md2.trainer.readlines = lambda path: ["synthetic 0 l"] * batch
    md2.trainer.monodepth2_models_path = "models"   # its option dump goes under log_dir
    with contextlib.redirect_stdout(io.StringIO()):   # it prints its settings
        trainer = md2.trainer.Trainer(opts)
    trainer.set_train()
    return trainer


def synthetic_inputs(batch, height, width, seed=0):
    """A batch in the layout of Monodepth2's KITTI dataset: ("color" / "color_aug", frame,
    scale) images (B, 3, H / 2^s, W / 2^s) in [0, 1] and ("K" / "inv_K", scale) (B, 4, 4).
    The step costs the same whatever the pixels are."""
    import torch

    gen = torch.Generator().manual_seed(seed)
    inputs = {}
    for s in SCALES:
        h, w = height // 2 ** s, width // 2 ** s
        for f in FRAME_IDS:
            inputs[("color", f, s)] = torch.rand(batch, 3, h, w, generator=gen)
            inputs[("color_aug", f, s)] = inputs[("color", f, s)].clone()
        K = torch.tensor(KITTI_K)
        K[0] *= w
        K[1] *= h
        inputs[("K", s)] = K.expand(batch, 4, 4).clone()
        inputs[("inv_K", s)] = torch.linalg.inv(K).expand(batch, 4, 4).clone()
    return inputs


def train_step(trainer, inputs):
    """One training step as `Trainer.run_epoch` does it."""
    _, losses = trainer.process_batch(inputs)
    trainer.model_optimizer.zero_grad()
    losses["loss"].backward()
    trainer.model_optimizer.step()


def truncated_normal(loc, scale, low, high):
    """Reparametrised sample of TN(loc, scale; low, high) by the inverse CDF, and its log
    density. The argument of ndtri is kept inside (0, 1): at exactly 0 or 1 it is +-inf and
    the gradient NaN."""
    import torch

    sp = torch.special
    a, b = sp.ndtr((low - loc) / scale), sp.ndtr((high - loc) / scale)
    u = torch.rand_like(loc)
    z = sp.ndtri((a + u * (b - a)).clamp(1e-6, 1.0 - 1e-6))
    x = loc + scale * z
    log_q = -0.5 * z ** 2 - 0.5 * torch.log(torch.tensor(2 * torch.pi)) - torch.log(scale) \
        - torch.log((b - a).clamp_min(1e-12))
    return x, log_q


def make_vdn_step(md2, trainer, samples, kl_weight=1e-2, prior_loc=0.5, prior_scale=2.0):
    """APPROXIMATION of a VDN step with a fixed prior, for timing only (neither VDN's code
    nor jaxdepth's): Monodepth2's Trainer step with its loss run in a Python loop over
    `samples` disparity samples.

    A second Monodepth2 `DepthDecoder` on the depth encoder's features gives a per-pixel
    scale (its sigmoid output mapped to [0.001, 0.3]), trained with the rest by the Trainer's
    Adam. Each sample draws, at every decoder scale, a truncated-normal disparity on the
    sigmoid interval [0, 1] around the depth decoder's output (at the decoder's resolution;
    jaxdepth samples at full resolution), puts it where the decoder's disparity was, and
    runs the Trainer's own `generate_images_pred` + `compute_losses` (so its identity
    reprojection is recomputed and its smoothness applied to the sample). The loss is the
    mean over samples plus kl_weight times a Monte-Carlo KL to TN(0.5, 2) on [0, 1].
    Every sample's graph is kept for the one backward pass, as a Python loop in PyTorch
    does.
    """
    import torch

    scale_decoder = md2.networks.DepthDecoder(trainer.models["encoder"].num_ch_enc, SCALES)
    scale_decoder.train()
    trainer.model_optimizer.add_param_group({"params": list(scale_decoder.parameters())})
    normaliser = torch.log(torch.special.ndtr(torch.tensor((1.0 - prior_loc) / prior_scale))
                           - torch.special.ndtr(torch.tensor((0.0 - prior_loc) / prior_scale)))

    def step(inputs):
        features = trainer.models["encoder"](inputs["color_aug", 0, 0])
        outputs = trainer.models["depth"](features)
        sigmas = {s: 1e-3 + 0.3 * d for (_, s), d in scale_decoder(features).items()}
        outputs.update(trainer.predict_poses(inputs, features))
        locs = {s: outputs[("disp", s)] for s in SCALES}
        total = 0.0
        for _ in range(samples):   # the Python loop over samples
            kl = 0.0
            for s in SCALES:
                x, log_q = truncated_normal(locs[s], sigmas[s], 0.0, 1.0)
                log_p = (-0.5 * ((x - prior_loc) / prior_scale) ** 2
                         - 0.5 * torch.log(torch.tensor(2 * torch.pi))
                         - torch.log(torch.tensor(prior_scale)) - normaliser)
                kl = kl + (log_q - log_p).mean()
                outputs[("disp", s)] = x
            trainer.generate_images_pred(inputs, outputs)
            losses = trainer.compute_losses(inputs, outputs)
            total = total + (losses["loss"] + kl_weight * kl / len(SCALES)) / samples
        trainer.model_optimizer.zero_grad()
        total.backward()
        trainer.model_optimizer.step()

    return step


class TorchSide:
    """The worker's state: Monodepth2 loaded once, one callable per configuration."""

    def __init__(self):
        self.md2 = None
        self.log_dir = tempfile.TemporaryDirectory(prefix="monodepth2_trainer_")
        self.calls = {}

    def hello(self, msg):
        """Loads torch and Monodepth2 (an import error is this command's answer)."""
        import torch

        torch.set_num_threads(int(msg.get("threads", THREADS)))
        self.md2 = self.md2 or load_monodepth2()
        return {"side": "pytorch", "python": platform.python_version(),
                "versions": {"torch": torch.__version__,
                             "monodepth2": importlib.metadata.version("monodepth2"),
                             "torchvision": _version("torchvision")},
                "threads": torch.get_num_threads(),
                "interop_threads": torch.get_num_interop_threads()}

    def setup(self, msg):
        import torch

        name, kind, b = msg["name"], msg["kind"], int(msg["batch"])
        h, w = int(msg["height"]), int(msg["width"])
        t0 = time.perf_counter()
        inputs = synthetic_inputs(b, h, w)
        if kind == "infer":
            encoder = self.md2.networks.ResnetEncoder(18, False)
            decoder = self.md2.networks.DepthDecoder(encoder.num_ch_enc, SCALES)
            encoder.eval()
            decoder.eval()
            image = inputs[("color", 0, 0)]

            def call():
                with torch.no_grad():
                    return decoder(encoder(image))
        else:
            trainer = make_trainer(self.md2, b, h, w, self.log_dir.name)
            if kind == "train":
                def call():
                    train_step(trainer, inputs)
            elif kind == "vdn":
                vdn = make_vdn_step(self.md2, trainer, int(msg["samples"]))

                def call():
                    vdn(inputs)
            else:
                raise ValueError(f"unknown kind {kind!r} (train, vdn, infer)")
        setup_s = time.perf_counter() - t0
        warmup_s = timed(call, int(msg.get("warmup", 2)))
        self.calls[name] = call
        return {"setup_s": setup_s, "warmup_s": warmup_s, "peak_rss_bytes": peak_rss_bytes()}

    def time(self, msg):
        return {"times_s": timed(self.calls[msg["name"]], int(msg["n"])),
                "peak_rss_bytes": peak_rss_bytes()}

    def peak(self, msg):
        import torch

        n = 2048
        a, b = torch.randn(n, n), torch.randn(n, n)
        torch.mm(a, b)
        best = min(timed(lambda: torch.mm(a, b), 5))
        return {"n": n, "gflops_best": 2.0 * n ** 3 / best / 1e9}

    def handlers(self):
        return {"hello": self.hello, "setup": self.setup, "time": self.time, "peak": self.peak}


def _version(dist):
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def check():
    """What this interpreter has of what the worker needs, as one JSON line."""
    found = {"python": platform.python_version(),
             "torch": _version("torch") if importlib.util.find_spec("torch") else None,
             "torchvision": _version("torchvision"), "pillow": _version("pillow"),
             "monodepth2": _version("monodepth2")}
    print(json.dumps(found))
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="print which of torch / torchvision / pillow / monodepth2 are there")
    args = ap.parse_args(argv)
    if args.check:
        return check()
    # Monodepth2 (2019) calls APIs that today's torch and torchvision warn about (positional
    # `pretrained`, grid_sample's align_corners default); they say nothing about speed.
    warnings.filterwarnings("ignore", category=UserWarning)
    inp, out = protocol_streams()
    side = TorchSide()
    serve(side.handlers(), inp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
