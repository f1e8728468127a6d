"""Weight import from PyTorch: numerical parity with torch networks, mapping rules, the CLI.

The parity tests run tests/torch_reference.py under a separate PyTorch interpreter
(JAXDEPTH_TORCH_PYTHON, default <repo>/.venv-torch/bin/python) and skip without it.
"""
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdepth.models import DepthDecoder, PoseDecoder, ResnetEncoder
from jaxdepth.models import convert

REPO = pathlib.Path(__file__).resolve().parents[1]
TORCH_PY = pathlib.Path(os.environ.get("JAXDEPTH_TORCH_PYTHON",
                                       REPO / ".venv-torch" / "bin" / "python"))


def _torch_reference(out_dir, *args):
    """Runs the torch reference script once and returns {case: {group: {key: array}}}."""
    if not TORCH_PY.is_file():
        pytest.skip(f"no PyTorch interpreter at {TORCH_PY} (set JAXDEPTH_TORCH_PYTHON or run "
                    "scripts/setup.sh --test)")
    out = out_dir / "ref.npz"
    proc = subprocess.run([str(TORCH_PY), str(REPO / "tests" / "torch_reference.py"), str(out),
                           *args], capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        if "No module named 'torch'" in proc.stderr:
            pytest.skip(f"{TORCH_PY} has no torch")
        raise AssertionError(f"torch_reference.py failed:\n{proc.stderr}")
    ref: dict = {}
    with np.load(out) as data:
        for name in data.files:
            case, group, key = name.split("/", 2)
            ref.setdefault(case, {}).setdefault(group, {})[key] = data[name]
    return ref


@pytest.fixture(scope="module")
def ref18(tmp_path_factory):
    return _torch_reference(tmp_path_factory.mktemp("torch18"))


def _nhwc(a):
    return np.transpose(a, (0, 2, 3, 1))


def _close(actual, expected, rtol=1e-4):
    """Relative agreement, with the absolute floor scaled by the reference's magnitude."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape
    np.testing.assert_allclose(actual, expected, rtol=rtol,
                               atol=rtol * float(np.abs(expected).max()))


def _inputs(case):
    return [_nhwc(case["in"][str(k)]) for k in range(len(case["in"]))]


def _check_encoder(case, num_layers, num_input_images):
    variables = convert.resnet_from_torch(case["sd"], num_layers, num_input_images)
    model = ResnetEncoder(num_layers, num_input_images)
    (x,) = _inputs(case)
    feats = jax.jit(lambda v, x: model.apply(v, x, train=False))(variables, x)
    for k, f in enumerate(feats):
        _close(f, _nhwc(case["eval"][str(k)]))
    feats, updated = jax.jit(lambda v, x: model.apply(v, x, train=True,
                                                      mutable=["batch_stats"]))(variables, x)
    for k, f in enumerate(feats):
        _close(f, _nhwc(case["train"][str(k)]))
    # Torch's updated running statistics, mapped by the same (eval-verified) key rules.
    after = convert.resnet_from_torch({**case["sd"], **case["after"]}, num_layers,
                                      num_input_images)
    moved = 0
    for path, want in jax.tree_util.tree_leaves_with_path(after["batch_stats"]):
        got = updated["batch_stats"]
        for p in path:
            got = got[p.key]
        _close(got, want)
        before = variables["batch_stats"]
        for p in path:
            before = before[p.key]
        moved += not np.allclose(before, want)
    assert moved == len(jax.tree_util.tree_leaves(after["batch_stats"]))


def test_resnet18_matches_torch_eval_train_and_running_stats(ref18):
    _check_encoder(ref18["enc3"], 18, 1)


def test_pose_encoder_6ch_matches_torch_with_monodepth2_keys(ref18):
    assert "encoder.conv1.weight" in ref18["enc6"]["sd"] and "height" in ref18["enc6"]["sd"]
    _check_encoder(ref18["enc6"], 18, 2)


def test_depth_decoder_matches_torch(ref18):
    case = ref18["depth"]
    variables = convert.depth_decoder_from_torch(case["sd"])
    cfg = convert.depth_decoder_config_from_torch(case["sd"])
    assert cfg == dict(num_ch_enc=(64, 64, 128, 256, 512), num_ch_dec=(16, 32, 64, 128, 256),
                       num_output_channels=1)
    outs = jax.jit(DepthDecoder().apply)(variables, tuple(_inputs(case)))
    assert len(outs) == 4
    for k, o in enumerate(outs):
        _close(o, _nhwc(case["eval"][str(k)]))


@pytest.mark.parametrize("name,n_in,n_frames", [("pose", 1, 2), ("pose2", 2, 1)])
def test_pose_decoder_matches_torch(ref18, name, n_in, n_frames):
    case = ref18[name]
    variables = convert.pose_decoder_from_torch(case["sd"])
    model = PoseDecoder(num_input_features=n_in, num_frames_to_predict_for=n_frames)
    axisangle, translation = model.apply(variables, [[x] for x in _inputs(case)])
    assert axisangle.shape == translation.shape == (2, n_frames, 3)
    _close(axisangle, case["eval"]["0"])
    _close(translation, case["eval"]["1"])


@pytest.mark.slow
def test_resnet50_matches_torch(tmp_path):
    ref = _torch_reference(tmp_path, "--arch", "50")
    _check_encoder(ref["enc3"], 50, 1)


# ---- mapping rules without torch: random state dicts with torchvision / Monodepth2 names ----

def _resnet18_state_dict(rng, in_ch=3, prefix=""):
    sd = {"conv1.weight": rng.normal(0, 0.05, (64, in_ch, 7, 7))}

    def bn(name, c):
        sd.update({f"{name}.weight": rng.uniform(0.5, 1.5, c), f"{name}.bias": rng.normal(0, .1, c),
                   f"{name}.running_mean": rng.normal(0, .1, c),
                   f"{name}.running_var": rng.uniform(0.5, 2, c),
                   f"{name}.num_batches_tracked": np.asarray(7)})

    bn("bn1", 64)
    cin = 64
    for stage, width in enumerate((64, 128, 256, 512), start=1):
        for b in range(2):
            p = f"layer{stage}.{b}"
            sd[f"{p}.conv1.weight"] = rng.normal(0, .05, (width, cin if b == 0 else width, 3, 3))
            sd[f"{p}.conv2.weight"] = rng.normal(0, .05, (width, width, 3, 3))
            bn(f"{p}.bn1", width)
            bn(f"{p}.bn2", width)
            if b == 0 and stage > 1:
                sd[f"{p}.downsample.0.weight"] = rng.normal(0, .05, (width, cin, 1, 1))
                bn(f"{p}.downsample.1", width)
        cin = width
    sd["fc.weight"], sd["fc.bias"] = rng.normal(size=(1000, 512)), np.zeros(1000)
    return {prefix + k: np.asarray(v, np.float32 if v.dtype.kind == "f" else v.dtype)
            for k, v in sd.items()}


def _depth_state_dict(rng):
    enc, dec = (64, 64, 128, 256, 512), (16, 32, 64, 128, 256)
    sd, k = {}, 0
    for i in range(4, -1, -1):
        for cin in (enc[4] if i == 4 else dec[i + 1], dec[i] + (enc[i - 1] if i else 0)):
            sd[f"decoder.{k}.conv.conv.weight"] = rng.normal(0, .05, (dec[i], cin, 3, 3))
            sd[f"decoder.{k}.conv.conv.bias"] = rng.normal(0, .05, dec[i])
            k += 1
    for s in range(4):
        sd[f"decoder.{10 + s}.conv.weight"] = rng.normal(0, .05, (1, dec[s], 3, 3))
        sd[f"decoder.{10 + s}.conv.bias"] = rng.normal(0, .05, 1)
    return {key: v.astype(np.float32) for key, v in sd.items()}


def _pose_state_dict(rng):
    shapes = [(256, 512, 1, 1), (256, 256, 3, 3), (256, 256, 3, 3), (12, 256, 1, 1)]
    sd = {}
    for k, s in enumerate(shapes):
        sd[f"net.{k}.weight"] = rng.normal(0, .05, s).astype(np.float32)
        sd[f"net.{k}.bias"] = rng.normal(0, .05, s[0]).astype(np.float32)
    return sd


def test_six_channel_conv1_from_imagenet_is_tiled_and_averaged():
    sd = _resnet18_state_dict(np.random.default_rng(0))
    v1 = convert.resnet_from_torch(sd, 18, 1)
    v2 = convert.resnet_from_torch(sd, 18, 2)
    k1, k2 = v1["params"]["conv1"]["kernel"], v2["params"]["conv1"]["kernel"]
    assert k2.shape == (7, 7, 6, 64)
    np.testing.assert_array_equal(k2[:, :, :3], k1 / 2)
    np.testing.assert_array_equal(k2[:, :, 3:], k1 / 2)
    # Identical frames: the 6-channel encoder responds exactly as the 3-channel one.
    x = jax.random.uniform(jax.random.key(0), (1, 64, 64, 3))
    f1 = ResnetEncoder(18, 1).apply(v1, x, train=False)
    f2 = ResnetEncoder(18, 2).apply(v2, jnp.concatenate([x, x], -1), train=False)
    for a, b in zip(f1, f2):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * float(jnp.abs(a).max()))


def test_resnet_mapping_names_and_checks():
    sd = _resnet18_state_dict(np.random.default_rng(1), prefix="encoder.")
    sd.update(height=np.asarray(192), width=np.asarray(640), use_stereo=np.asarray(False))
    v = convert.resnet_from_torch(sd)
    bs, p = v["batch_stats"], v["params"]
    np.testing.assert_array_equal(p["layer2_0"]["downsample_conv"]["kernel"],
                                  sd["encoder.layer2.0.downsample.0.weight"].transpose(2, 3, 1, 0))
    np.testing.assert_array_equal(bs["layer3_1"]["bn2"]["var"],
                                  sd["encoder.layer3.1.bn2.running_var"])
    np.testing.assert_array_equal(p["bn1"]["scale"], sd["encoder.bn1.weight"])
    assert convert.infer_resnet_config(sd) == (18, 3)
    with pytest.raises(ValueError, match="ResNet-18, but num_layers=34"):
        convert.resnet_from_torch(sd, num_layers=34)
    with pytest.raises(ValueError, match="layer9.bogus"):
        convert.resnet_from_torch({**sd, "encoder.layer9.bogus": np.zeros(1)})
    missing = {k: v for k, v in sd.items() if k != "encoder.layer4.1.bn2.running_mean"}
    with pytest.raises(ValueError, match="layer4_1/bn2/mean"):
        convert.resnet_from_torch(missing)
    with pytest.raises(ValueError, match="takes 3 input channels; expected 4"):
        convert.resnet_from_torch(sd, in_channels=4)
    bad = {**sd, "encoder.layer1.0.conv2.weight": np.zeros((64, 64, 1, 1), np.float32)}
    with pytest.raises(ValueError, match="layer1.0.conv2.weight"):
        convert.resnet_from_torch(bad)


def test_decoder_mappings_index_order():
    rng = np.random.default_rng(2)
    sd = _depth_state_dict(rng)
    p = convert.depth_decoder_from_torch(sd)["params"]
    # ModuleList order: upconv (4,0), (4,1), (3,0), ..., (0,1), then heads for s = 0..3.
    np.testing.assert_array_equal(p["upconv_3_1"]["bias"], sd["decoder.3.conv.conv.bias"])
    np.testing.assert_array_equal(p["upconv_0_0"]["kernel"],
                                  sd["decoder.8.conv.conv.weight"].transpose(2, 3, 1, 0))
    np.testing.assert_array_equal(p["head_2"]["bias"], sd["decoder.12.conv.bias"])
    with pytest.raises(ValueError, match="decoder.13"):
        convert.depth_decoder_from_torch(sd, scales=(0, 1, 2))
    psd = _pose_state_dict(rng)
    pp = convert.pose_decoder_from_torch(psd)["params"]
    np.testing.assert_array_equal(pp["pose_1"]["bias"], psd["net.2.bias"])
    assert convert.pose_decoder_config_from_torch(psd) == dict(
        num_input_features=1, num_frames_to_predict_for=2, in_channels=512)
    assert {convert.detect_kind(s) for s in (sd, psd)} == {"depth", "pose"}


def test_save_load_roundtrip(tmp_path):
    v = convert.resnet_from_torch(_resnet18_state_dict(np.random.default_rng(3)))
    path = convert.save_variables(tmp_path / "enc", v)  # no suffix appended
    assert path == tmp_path / "enc"
    back = convert.load_variables(path)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(v)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(v)):
        np.testing.assert_array_equal(a, b)


def test_pth_without_torch_says_how(tmp_path):
    try:
        import torch  # noqa: F401
        pytest.skip("torch is importable in this interpreter")
    except ImportError:
        pass
    (tmp_path / "x.pth").write_bytes(b"not a pickle")
    with pytest.raises(ImportError, match="needs PyTorch"):
        convert.load_state_dict(tmp_path / "x.pth")


def test_cli_converts_model_folder_and_single_file(tmp_path):
    rng = np.random.default_rng(4)
    src = tmp_path / "mono"
    src.mkdir()
    enc = _resnet18_state_dict(rng, prefix="encoder.")
    enc.update(height=np.asarray(192), width=np.asarray(640), use_stereo=np.asarray(False))
    parts = {"encoder": enc, "depth": _depth_state_dict(rng),
             "pose_encoder": _resnet18_state_dict(rng, in_ch=6, prefix="encoder."),
             "pose": _pose_state_dict(rng)}
    for name, sd in parts.items():
        np.savez(src / f"{name}.npz", **sd)
    imagenet = tmp_path / "resnet18.npz"
    np.savez(imagenet, **_resnet18_state_dict(rng))
    cli = [sys.executable, str(REPO / "bin" / "convert_weights.py")]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    run = subprocess.run(cli + ["--input", str(src), "--output", str(tmp_path / "out")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    direct = {"encoder": convert.resnet_from_torch(enc),
              "depth": convert.depth_decoder_from_torch(parts["depth"]),
              "pose_encoder": convert.resnet_from_torch(parts["pose_encoder"],
                                                        num_input_images=2),
              "pose": convert.pose_decoder_from_torch(parts["pose"])}
    for name, want in direct.items():
        got = convert.load_variables(tmp_path / "out" / f"{name}.npz")
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            np.testing.assert_array_equal(a, b)
    run = subprocess.run(cli + ["--input", str(imagenet), "--output", str(tmp_path / "p.npz"),
                                "--num_input_images", "2"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    got = convert.load_variables(tmp_path / "p.npz")
    assert got["params"]["conv1"]["kernel"].shape == (7, 7, 6, 64)
    run = subprocess.run(cli + ["--input", str(imagenet), "--output", str(tmp_path / "q.npz"),
                                "--num_layers", "50"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode != 0 and "ResNet-18, but num_layers=50" in run.stderr
