"""Config dataclasses, flags and ImageNet weight grafting (no compiled train step)."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdepth.models.convert import save_variables
from jaxdepth.models.pretrained import apply_imagenet_weights
from jaxdepth.models.resnet import ResnetEncoder
from jaxdepth import config as C
from jaxdepth.training import step as S
from jaxdepth import methods
from jaxdepth.config import Config, ConfigError, replace


def test_flag_names_are_unique_across_sections():
    names = [f.name for sec in dataclasses.fields(Config)
             for f in dataclasses.fields(sec.default_factory)]
    assert len(names) == len(set(names))


def test_config_json_round_trip():
    cfg = replace(Config(), data=dict(frame_ids=(0, -1, 1, 2)), optim=dict(batch_size=3))
    assert Config.from_dict(__import__("json").loads(cfg.to_json())) == cfg


@pytest.mark.parametrize("changes, flag", [
    (dict(data=dict(height=100)), "--height=100"),
    (dict(data=dict(width=0)), "--width=0"),
    (dict(data=dict(frame_ids=(-1, 0, 1))), "--frame_ids"),
    (dict(model=dict(num_layers=20)), "--num_layers=20"),
    (dict(model=dict(min_depth=10.0, max_depth=1.0)), "--min_depth"),
    (dict(optim=dict(batch_size=0)), "--batch_size=0"),
    (dict(data=dict(zoom_prob=2.0)), "--zoom_prob=2.0"),
])
def test_validate_names_the_flag(changes, flag):
    with pytest.raises(ConfigError, match=flag.replace("[", r"\[")):
        C.validate(replace(Config(), **changes))


def test_lr_boundary_is_exact_epoch_count():
    # 15 epochs at the initial rate, then the decayed one (no PyTorch >= 1.1 off-by-one)
    cfg = Config()
    opt, schedule = methods.make_optimizer(cfg, steps_per_epoch=10)
    assert float(schedule(149)) == pytest.approx(1e-4)
    assert float(schedule(150)) == pytest.approx(1e-5)
    assert C.lr_boundaries(cfg.optim, 10) == {150: 0.1}


def test_lr_warmup_ramps_linearly_then_keeps_the_step_decay():
    cfg = replace(Config(), optim=dict(learning_rate=5e-4, lr_warmup_epochs=2, num_epochs=20,
                                       scheduler_step_size=15))
    opt, schedule = methods.make_optimizer(cfg, steps_per_epoch=10)
    # update k of the 20 warm-up updates runs at (k + 1) / 20 of the rate
    for k in (0, 4, 18):
        assert float(schedule(k)) == pytest.approx(5e-4 * (k + 1) / 20)
    assert float(schedule(19)) == pytest.approx(5e-4)
    assert float(schedule(149)) == pytest.approx(5e-4)
    assert float(schedule(150)) == pytest.approx(5e-5)
    # Adam's first update is -lr * g / (|g| + eps) per weight: the ramp scales it by 1 / 20
    params = {"w": jnp.array([2.0, -3.0])}
    g = np.array([0.5, -4.0], np.float32)
    updates, _ = opt.update({"w": jnp.asarray(g)}, opt.init(params), params)
    np.testing.assert_allclose(updates["w"], -5e-4 / 20 * g / (np.abs(g) + 1e-8), rtol=1e-5)
    with pytest.raises(ConfigError, match="--lr_warmup_epochs=20"):
        C.validate(replace(cfg, optim=dict(lr_warmup_epochs=20)))


def _random_resnet_variables(seed=0):
    enc = ResnetEncoder(num_layers=18)
    shapes = jax.eval_shape(lambda: enc.init(jax.random.key(0), jnp.zeros((1, 64, 64, 3)),
                                             train=False))
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda s: rng.standard_normal(s.shape).astype(np.float32), shapes)


def test_imagenet_weights_fill_both_encoders_and_average_conv1(tmp_path):
    cfg = replace(Config(), data=dict(height=64, width=96), optim=dict(batch_size=1))
    m = methods.get(cfg)
    opt, _ = methods.make_optimizer(cfg, 10)
    from jaxdepth.data.batch import Batch

    spec = Batch(images=jax.ShapeDtypeStruct((1, 3, 64, 96, 3), jnp.float32),
                 images_aug=jax.ShapeDtypeStruct((1, 3, 64, 96, 3), jnp.float32),
                 K=jax.ShapeDtypeStruct((1, 3, 3), jnp.float32))
    state = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype),
                         S.abstract_state(m.model, opt, spec))
    src = _random_resnet_variables()
    path = save_variables(tmp_path / "r18.npz", src)
    out = apply_imagenet_weights(state, str(path))
    dep = out["params"]["depth"]["encoder"]
    np.testing.assert_array_equal(dep["layer3_1"]["conv2"]["kernel"],
                                  src["params"]["layer3_1"]["conv2"]["kernel"])
    np.testing.assert_array_equal(out["batch_stats"]["depth"]["encoder"]["bn1"]["mean"],
                                  src["batch_stats"]["bn1"]["mean"])
    k3 = src["params"]["conv1"]["kernel"]
    k6 = np.asarray(out["params"]["pose"]["encoder"]["conv1"]["kernel"])
    assert k6.shape == (7, 7, 6, 64)
    np.testing.assert_allclose(k6[:, :, :3] + k6[:, :, 3:], k3 * 1.0, rtol=1e-6)
    np.testing.assert_allclose(k6[:, :, :3], k3 / 2, rtol=1e-6)
    # untouched: the decoders, the optimiser state
    assert not np.any(np.asarray(out["params"]["depth"]["decoder"]["head_0"]["kernel"]))
    with pytest.raises(FileNotFoundError, match="convert_weights"):
        apply_imagenet_weights(state, str(tmp_path / "missing.npz"))
    bad = _random_resnet_variables()
    bad["params"]["conv1"]["kernel"] = bad["params"]["conv1"]["kernel"][:5]
    with pytest.raises(ValueError, match="conv1"):
        apply_imagenet_weights(state, str(save_variables(tmp_path / "bad.npz", bad)))
