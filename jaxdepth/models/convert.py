"""Import PyTorch weights (torchvision ResNets, Monodepth2 models) into jaxdepth variables.

Every converter takes a state dict as a mapping of PyTorch names to numpy arrays (from
`load_state_dict`, a `.npz`, or `{k: v.numpy()}`) and returns Flax variables
`{'params': ..., 'batch_stats': ...}` (decoders have `params` only) as nested dicts of
float32 numpy arrays. The mapping is exact and strict: every tensor must land on a parameter
of the jaxdepth module with the right shape, and every parameter must be filled.

    conv weight (O, I, kh, kw) -> kernel (kh, kw, I, O)      transpose(2, 3, 1, 0)
    BN weight, bias            -> params scale, bias
    BN running_mean, var       -> batch_stats mean, var      (num_batches_tracked dropped)

Checkpoints on disk: `save_variables` / `load_variables` use one `.npz` whose keys are the
'/'-joined tree paths ('params/conv1/kernel'); `convert_checkpoint` backs bin/convert_weights.py.
"""
from __future__ import annotations

import json
import pathlib
import pickle
import re
import zipfile
from typing import Dict, Mapping, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdepth.data.errors import DataError
from jaxdepth.models.depth_decoder import DepthDecoder
from jaxdepth.models.pose_decoder import PoseDecoder
from jaxdepth.models.resnet import RESNET_LAYOUTS, ResnetEncoder

# Non-tensor entries Monodepth2 stores in encoder.pth.
_METADATA_KEYS = frozenset({"height", "width", "use_stereo"})
_BN_LEAVES = {"weight": ("params", "scale"), "bias": ("params", "bias"),
              "running_mean": ("batch_stats", "mean"), "running_var": ("batch_stats", "var")}
_RESNET_TOP = re.compile(r"^(conv1|bn1)\.(\w+)$")
_RESNET_BLOCK = re.compile(r"^layer([1-4])\.(\d+)\.(conv[1-3]|bn[1-3])\.(\w+)$")
_RESNET_DOWN = re.compile(r"^layer([1-4])\.(\d+)\.downsample\.([01])\.(\w+)$")
MONODEPTH2_PARTS = ("encoder", "depth", "pose_encoder", "pose")

Path = Tuple[str, ...]


def _oihw_to_hwio(w) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(w, np.float32).transpose(2, 3, 1, 0))


def _strip(state_dict: Mapping[str, np.ndarray], prefix: str) -> Dict[str, np.ndarray]:
    """Drops a DataParallel 'module.' prefix and the given prefix where every key has it."""
    sd = dict(state_dict)
    for p in ("module.", prefix):
        if p and sd and all(k.startswith(p) or k in _METADATA_KEYS for k in sd):
            sd = {(k[len(p):] if k.startswith(p) else k): v for k, v in sd.items()}
    return sd


def infer_resnet_config(state_dict: Mapping[str, np.ndarray]) -> Tuple[int, int]:
    """(num_layers, conv1 input channels) of a torchvision / Monodepth2 ResNet state dict."""
    sd = _strip(state_dict, "encoder.")
    if "conv1.weight" not in sd:
        raise ValueError("state dict has no 'conv1.weight' (nor 'encoder.conv1.weight'): not a "
                         f"ResNet; first keys: {sorted(sd)[:5]}")
    blocks = []
    for stage in range(1, 5):
        ids = {int(m.group(2)) for k in sd if (m := _RESNET_BLOCK.match(k)) and
               m.group(1) == str(stage)}
        blocks.append(len(ids))
    bottleneck = any(k.endswith(".conv3.weight") for k in sd)
    for n, (layout, is_bottleneck) in RESNET_LAYOUTS.items():
        if tuple(blocks) == layout and bottleneck == is_bottleneck:
            return n, int(np.shape(sd["conv1.weight"])[1])
    raise ValueError(f"state dict has blocks per stage {tuple(blocks)} (bottleneck="
                     f"{bottleneck}), which matches no ResNet in {sorted(RESNET_LAYOUTS)}")


def resnet_from_torch(state_dict: Mapping[str, np.ndarray], num_layers: int = 18,
                      num_input_images: int = 1, in_channels: int = 3) -> dict:
    """Variables for `ResnetEncoder(num_layers, num_input_images, in_channels)`.

    Accepts torchvision keys ('conv1.weight', 'layer1.0.bn1.running_var', ...; 'fc.*' is
    ignored) and Monodepth2 encoder.pth / pose_encoder.pth keys ('encoder.' prefix; the
    'height', 'width', 'use_stereo' entries are ignored). A conv1 with `in_channels` inputs
    (ImageNet weights) for num_input_images > 1 is tiled along its input-channel axis and
    divided by num_input_images, so identical frames give the single-image response.
    """
    sd = _strip(state_dict, "encoder.")
    found, _ = infer_resnet_config(sd)
    if found != num_layers:
        raise ValueError(f"state dict is a ResNet-{found}, but num_layers={num_layers}")
    flat, origin, unexpected = {}, {}, []
    for key, value in sd.items():
        path = _resnet_path(key)
        if path is None:
            if not (key in _METADATA_KEYS or key.startswith("fc.")
                    or key.endswith("num_batches_tracked")):
                unexpected.append(key)
            continue
        is_conv = path[-1] == "kernel"
        flat[path] = _oihw_to_hwio(value) if is_conv else np.asarray(value, np.float32)
        origin[path] = key
    _raise_unexpected(unexpected, "ResNet")
    want = in_channels * num_input_images
    k1 = flat.get(("params", "conv1", "kernel"))
    if k1 is not None and k1.shape[2] != want:
        if k1.shape[2] == in_channels:
            # Averaged, not summed: the pre-activation scale of conv1 is kept.
            flat[("params", "conv1", "kernel")] = np.tile(
                k1, (1, 1, num_input_images, 1)) / np.float32(num_input_images)
        else:
            raise ValueError(f"conv1.weight takes {k1.shape[2]} input channels; expected "
                             f"{want} (in_channels={in_channels} x num_input_images="
                             f"{num_input_images}) or {in_channels} to tile")
    model = ResnetEncoder(num_layers, num_input_images, in_channels)
    x = jax.ShapeDtypeStruct((1, 64, 64, want), jnp.float32)
    expected = jax.eval_shape(lambda x: model.init(jax.random.key(0), x, train=False), x)
    return _build(flat, origin, expected, f"ResNet-{num_layers}")


def _resnet_path(key: str) -> Optional[Path]:
    if m := _RESNET_TOP.match(key):
        module, leaf, owner = m.group(1), m.group(2), ()
    elif m := _RESNET_BLOCK.match(key):
        module, leaf, owner = m.group(3), m.group(4), (f"layer{m.group(1)}_{m.group(2)}",)
    elif m := _RESNET_DOWN.match(key):
        module = "downsample_conv" if m.group(3) == "0" else "downsample_bn"
        leaf, owner = m.group(4), (f"layer{m.group(1)}_{m.group(2)}",)
    else:
        return None
    if "conv" in module:
        return ("params",) + owner + (module, "kernel") if leaf == "weight" else None
    if leaf not in _BN_LEAVES:
        return None
    collection, name = _BN_LEAVES[leaf]
    return (collection,) + owner + (module, name)


def depth_decoder_config_from_torch(state_dict: Mapping[str, np.ndarray]) -> dict:
    """DepthDecoder keyword arguments (num_ch_enc, num_ch_dec, num_output_channels) that a
    Monodepth2 depth.pth state dict was built with, read off its weight shapes."""
    sd = _strip(state_dict, "")

    def w(k):
        name = f"decoder.{k}.conv.conv.weight"
        if name not in sd:
            raise ValueError(f"depth decoder state dict lacks '{name}'")
        return np.shape(sd[name])

    dec = [w(2 * (4 - i))[0] for i in range(5)]
    enc = [0] * 5
    enc[4] = w(0)[1]
    for i in range(1, 5):
        enc[i - 1] = w(2 * (4 - i) + 1)[1] - dec[i]
    head = sd.get("decoder.10.conv.weight")
    if head is None:
        raise ValueError("depth decoder state dict lacks 'decoder.10.conv.weight' (first head)")
    return dict(num_ch_enc=tuple(int(c) for c in enc), num_ch_dec=tuple(int(c) for c in dec),
                num_output_channels=int(np.shape(head)[0]))


def depth_decoder_from_torch(state_dict: Mapping[str, np.ndarray],
                             scales: Sequence[int] = (0, 1, 2, 3)) -> dict:
    """Variables for `DepthDecoder(scales=scales, **depth_decoder_config_from_torch(sd))`.

    Monodepth2 keeps its convs in a ModuleList in insertion order: upconv (i, 0), (i, 1) for
    i = 4..0 are 'decoder.{2 (4 - i) + j}.conv.conv.*', then one head per scale,
    'decoder.{10 + k}.conv.*' for s = scales[k].
    """
    sd = _strip(state_dict, "")
    cfg = depth_decoder_config_from_torch(sd)
    names = {2 * (4 - i) + j: f"upconv_{i}_{j}" for i in range(5) for j in range(2)}
    names.update({10 + k: f"head_{s}" for k, s in enumerate(scales)})
    flat, origin, unexpected = {}, {}, []
    for key, value in sd.items():
        m = re.match(r"^decoder\.(\d+)\.conv\.(conv\.)?(weight|bias)$", key)
        idx = int(m.group(1)) if m else -1
        if not m or idx not in names or (m.group(2) is None) != (idx >= 10):
            unexpected.append(key)
            continue
        leaf = "kernel" if m.group(3) == "weight" else "bias"
        path = ("params", names[idx], leaf)
        flat[path] = _oihw_to_hwio(value) if leaf == "kernel" else np.asarray(value, np.float32)
        origin[path] = key
    _raise_unexpected(unexpected, f"depth decoder (scales={tuple(scales)})")
    model = DepthDecoder(scales=tuple(scales), **cfg)
    feats = tuple(jax.ShapeDtypeStruct((1, 2 ** (4 - k), 2 ** (4 - k), c), jnp.float32)
                  for k, c in enumerate(cfg["num_ch_enc"]))
    expected = jax.eval_shape(lambda f: model.init(jax.random.key(0), f), feats)
    return _build(flat, origin, expected, "depth decoder")


def pose_decoder_config_from_torch(state_dict: Mapping[str, np.ndarray]) -> dict:
    """PoseDecoder keyword arguments of a Monodepth2 pose.pth state dict, plus 'in_channels'
    (channels of the encoder's last feature map, not a PoseDecoder field)."""
    sd = _strip(state_dict, "")
    for k in range(4):
        if f"net.{k}.weight" not in sd:
            raise ValueError(f"pose decoder state dict lacks 'net.{k}.weight'")
    return dict(num_input_features=int(np.shape(sd["net.1.weight"])[1]) // 256,
                num_frames_to_predict_for=int(np.shape(sd["net.3.weight"])[0]) // 6,
                in_channels=int(np.shape(sd["net.0.weight"])[1]))


def pose_decoder_from_torch(state_dict: Mapping[str, np.ndarray]) -> dict:
    """Variables for `PoseDecoder` from Monodepth2 pose.pth keys: its ModuleList holds
    squeeze, pose_0, pose_1, pose_2 as 'net.0' .. 'net.3'."""
    sd = _strip(state_dict, "")
    cfg = pose_decoder_config_from_torch(sd)
    names = ("squeeze", "pose_0", "pose_1", "pose_2")
    flat, origin, unexpected = {}, {}, []
    for key, value in sd.items():
        m = re.match(r"^net\.([0-3])\.(weight|bias)$", key)
        if not m:
            unexpected.append(key)
            continue
        leaf = "kernel" if m.group(2) == "weight" else "bias"
        path = ("params", names[int(m.group(1))], leaf)
        flat[path] = _oihw_to_hwio(value) if leaf == "kernel" else np.asarray(value, np.float32)
        origin[path] = key
    _raise_unexpected(unexpected, "pose decoder")
    c = cfg.pop("in_channels")
    model = PoseDecoder(**cfg)
    feats = [[jax.ShapeDtypeStruct((1, 2, 2, c), jnp.float32)]] * cfg["num_input_features"]
    expected = jax.eval_shape(lambda f: model.init(jax.random.key(0), f), feats)
    return _build(flat, origin, expected, "pose decoder")


def _raise_unexpected(keys, what):
    if keys:
        raise ValueError(f"{len(keys)} state-dict keys do not belong to a {what}: "
                         f"{sorted(keys)[:8]}")


def _build(flat: Dict[Path, np.ndarray], origin: Dict[Path, str], expected, what) -> dict:
    """Nests `flat` after checking it fills exactly the tree `expected` (ShapeDtypeStructs)."""
    want = {tuple(k.key for k in p): leaf.shape
            for p, leaf in jax.tree_util.tree_flatten_with_path(expected)[0]}
    missing = sorted("/".join(p) for p in want if p not in flat)
    if missing:
        raise ValueError(f"{what}: state dict lacks tensors for {len(missing)} parameters, "
                         f"e.g. {missing[:5]}")
    for path, value in flat.items():
        if path not in want:
            raise ValueError(f"{what}: '{origin[path]}' maps to {'/'.join(path)}, which the "
                             "module does not have")
        if value.shape != tuple(want[path]):
            raise ValueError(f"{what}: '{origin[path]}' gives {'/'.join(path)} shape "
                             f"{value.shape}, the module expects {tuple(want[path])}")
    return _unflatten(flat)


def _unflatten(flat: Mapping[Path, np.ndarray]) -> dict:
    tree: dict = {}
    for path, value in sorted(flat.items()):
        node = tree
        for name in path[:-1]:
            node = node.setdefault(name, {})
        node[path[-1]] = value
    return tree


def save_variables(path, variables: Mapping) -> pathlib.Path:
    """Writes a variables tree as one .npz with '/'-joined keys; returns the path."""
    path = pathlib.Path(path)
    flat = {"/".join(k.key for k in p): np.asarray(v)
            for p, v in jax.tree_util.tree_flatten_with_path(variables)[0]}
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:  # a file object: np.savez would otherwise append '.npz'
        np.savez(f, **flat)
    return path


def load_variables(path) -> dict:
    """Reads a `save_variables` .npz back into nested dicts of numpy arrays."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"load_variables: no such file {path}")
    return _unflatten({tuple(k.split("/")): v for k, v in _read_npz(path).items()})


def _read_npz(path: pathlib.Path) -> Dict[str, np.ndarray]:
    """{name: array} of an .npz; DataError naming the file when it is not a complete .npz
    of plain arrays (garbage, truncated, or holding pickled objects, which are never
    unpickled)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise ValueError("a single .npy array, not an .npz archive")
            return {k: data[k] for k in data.files}
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as err:
        reason = " ".join(str(err).split()) or type(err).__name__
        if "pickle" in reason.lower():   # numpy's text advises unpickling: not an option here
            reason = "numpy finds pickled data in it, and jaxdepth never unpickles a file"
        raise DataError(f"not a readable .npz of plain arrays ({reason}); garbage or "
                        "truncated?", str(path)) from None


def load_state_dict(path) -> Dict[str, np.ndarray]:
    """A PyTorch state dict as {name: numpy array} from .npz, or .pth / .pt via torch."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such checkpoint file {path}")
    if path.suffix == ".npz":
        return _read_npz(path)
    if path.suffix not in (".pth", ".pt"):
        raise ValueError(f"{path}: expected a .pth, .pt or .npz state dict")
    try:
        import torch  # optional: only needed to read PyTorch pickles
    except ImportError as e:
        raise ImportError(
            f"reading {path} needs PyTorch, which is an optional extra. Install it, or save "
            "the state dict as .npz where torch is available: numpy.savez('model.npz', **{k: "
            "numpy.asarray(v) for k, v in torch.load(path, weights_only=True).items()})") from e

    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        # weights_only=True refuses every global but tensors' own: no code from the file runs.
        raise DataError("refused: not a plain PyTorch state dict (its pickle names objects "
                        "other than tensors, or is not a pickle at all)", str(path)) from None
    except (RuntimeError, EOFError, OSError, ValueError) as err:
        first = (str(err).splitlines() or [type(err).__name__])[0]
        raise DataError(f"not a readable PyTorch file, truncated? ({first})", str(path)) from None
    if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: expected a state dict, got {type(obj).__name__}")
    return {k: (v.detach().cpu().numpy() if torch.is_tensor(v) else np.asarray(v))
            for k, v in obj.items()}


def detect_kind(state_dict: Mapping[str, np.ndarray]) -> str:
    """'resnet', 'depth' or 'pose' from the key names of a state dict."""
    keys = set(_strip(state_dict, ""))
    if any(k.startswith("decoder.") for k in keys):
        return "depth"
    if any(k.startswith("net.") for k in keys):
        return "pose"
    if "conv1.weight" in keys or "encoder.conv1.weight" in keys:
        return "resnet"
    raise ValueError(f"unrecognised state dict (not a ResNet, depth or pose decoder); first "
                     f"keys: {sorted(keys)[:5]}")


def convert_state_dict(state_dict: Mapping[str, np.ndarray], num_layers: Optional[int] = None,
                       num_input_images: Optional[int] = None) -> Tuple[str, dict]:
    """(kind, variables) for any supported state dict; ResNet settings default to the stored
    ones (num_input_images from conv1's channels)."""
    kind = detect_kind(state_dict)
    if kind == "depth":
        return kind, depth_decoder_from_torch(state_dict)
    if kind == "pose":
        return kind, pose_decoder_from_torch(state_dict)
    found_layers, in_ch = infer_resnet_config(state_dict)
    return kind, resnet_from_torch(state_dict, num_layers or found_layers,
                                   num_input_images or max(in_ch // 3, 1))


def convert_checkpoint(input_path, output, num_layers: Optional[int] = None,
                       num_input_images: Optional[int] = None) -> list:
    """Converts a .pth / .pt / .npz state dict, or a Monodepth2 model folder, to .npz files.

    A file goes to `output` if that ends in .npz, else to output/{encoder,depth,pose}.npz by
    kind. A folder's encoder / depth / pose_encoder / pose (.pth, .pt or .npz) go to
    output/<same name>.npz, ResNet settings read from the weights, and the training size
    stored in encoder.pth (height, width, use_stereo) to output/monodepth2.json. Returns the
    written paths.
    """
    src, out = pathlib.Path(input_path), pathlib.Path(output)
    if src.is_dir():
        if out.suffix == ".npz":
            raise ValueError(f"--output {out}: a model folder converts to a folder, not one .npz")
        parts = []
        for name in MONODEPTH2_PARTS:
            files = [f for ext in (".pth", ".pt", ".npz") if (f := src / f"{name}{ext}").is_file()]
            parts += [(name, files[0])] if files else []
        if not parts:
            raise FileNotFoundError(f"{src}: no {'/'.join(MONODEPTH2_PARTS)}.pth (or .npz) here")
        written, meta = [], {}
        for name, f in parts:
            sd = load_state_dict(f)
            if name == "encoder":
                meta = {k: np.asarray(sd[k]).item() for k in sorted(_METADATA_KEYS) if k in sd}
            written.append(save_variables(out / f"{name}.npz",
                                          convert_state_dict(sd, num_layers)[1]))
        if meta:
            # The training size Monodepth2 keeps in encoder.pth: evaluation and inference
            # resize to it (models.pretrained.load_monodepth2_folder reads this file).
            (out / "monodepth2.json").write_text(json.dumps(meta, indent=2) + "\n")
            written.append(out / "monodepth2.json")
        return written
    kind, variables = convert_state_dict(load_state_dict(src), num_layers, num_input_images)
    if out.suffix != ".npz":
        out = out / f"{'encoder' if kind == 'resnet' else kind}.npz"
    return [save_variables(out, variables)]
