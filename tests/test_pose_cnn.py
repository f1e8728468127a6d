"""PoseCNN (Monodepth2's posecnn option): against a second formulation in NCHW with explicit
padding, and its use as the pose network of Monodepth2Net."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdepth.models.monodepth2_net import Monodepth2Net
from jaxdepth.models.pose_cnn import CHANNELS, KERNELS, PoseCNN
from jaxdepth.config import Config, ConfigError, replace, validate


def _reference(params, frames):
    """NCHW / OIHW convolutions, zero padding k // 2 on both sides, stride 2, ReLU."""
    x = jnp.transpose((frames - 0.45) / 0.225, (0, 3, 1, 2))
    for i, k in enumerate(KERNELS):
        p = params[f"conv{i}"]
        w = jnp.transpose(p["kernel"], (3, 2, 0, 1))
        x = jax.lax.conv_general_dilated(x, w, (2, 2), [(k // 2, k // 2)] * 2,
                                         precision=jax.lax.Precision.HIGHEST)
        x = jax.nn.relu(x + p["bias"][None, :, None, None])
    p = params["pose_conv"]
    x = jnp.einsum("bchw,co->bo", x, p["kernel"][0, 0]) / (x.shape[2] * x.shape[3]) + p["bias"]
    return 0.01 * x


def test_pose_cnn_matches_second_formulation():
    frames = jax.random.uniform(jax.random.key(1), (2, 64, 96, 6))
    net = PoseCNN(num_frames_to_predict_for=2)
    variables = net.init(jax.random.key(0), frames)
    assert "batch_stats" not in variables
    assert [variables["params"][f"conv{i}"]["kernel"].shape[-1] for i in range(7)] == list(CHANNELS)
    axisangle, translation = net.apply(variables, frames)
    assert axisangle.shape == translation.shape == (2, 2, 3)
    ref = np.asarray(_reference(variables["params"], frames)).reshape(2, 2, 6)
    np.testing.assert_allclose(np.asarray(axisangle), ref[..., :3], rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(np.asarray(translation), ref[..., 3:], rtol=1e-4, atol=1e-7)
    # Not a constant: the output depends on the frames.
    other = net.apply(variables, frames[::-1])[1]
    assert np.abs(np.asarray(other) - np.asarray(translation)[::-1]).max() < 1e-6
    assert np.abs(np.asarray(translation[0] - translation[1])).max() > 1e-6


def test_pose_cnn_rejects_bad_channels():
    with pytest.raises(ValueError, match="3 F"):
        PoseCNN().init(jax.random.key(0), jnp.zeros((1, 64, 64, 4)))


def test_monodepth2net_with_pose_cnn():
    class B:  # the fields Monodepth2Net reads
        images_aug = jax.random.uniform(jax.random.key(2), (2, 3, 64, 96, 3))

    net = Monodepth2Net(frame_ids=(0, -1, 1), pose_num_layers=0)
    variables = net.init(jax.random.key(0), B, train=False)
    assert "cnn" in variables["params"]["pose"]
    assert "pose" not in variables.get("batch_stats", {})
    out = net.apply(variables, B, train=False)
    assert out.translation.shape == (2, 2, 3)
    # The pair is temporally ordered: frame -1 sees (source, target), frame +1 (target, source).
    cnn = PoseCNN(num_frames_to_predict_for=1)
    v = {"params": variables["params"]["pose"]["cnn"]}
    imgs = B.images_aug
    t_prev = cnn.apply(v, jnp.concatenate([imgs[:, 1], imgs[:, 0]], -1))[1][:, 0]
    t_next = cnn.apply(v, jnp.concatenate([imgs[:, 0], imgs[:, 2]], -1))[1][:, 0]
    np.testing.assert_allclose(np.asarray(out.translation[:, 0]), np.asarray(t_prev), atol=1e-7)
    np.testing.assert_allclose(np.asarray(out.translation[:, 1]), np.asarray(t_next), atol=1e-7)


def test_config_pose_num_layers():
    cfg = Config()
    validate(replace(cfg, model=dict(pose_num_layers=0)))
    with pytest.raises(ConfigError, match="--pose_num_layers=17"):
        validate(replace(cfg, model=dict(pose_num_layers=17)))

