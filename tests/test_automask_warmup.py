"""--automask_warmup_epochs: the first epochs train with the objective minus the automask."""
import glob
import struct

import jax
import numpy as np
import pytest

from jaxdepth.data.batch import Batch
from jaxdepth import methods
from jaxdepth.config import Config, ConfigError, replace, validate

from training_fixtures import make_dataset, tiny_config


def _batch(seed=0, b=2, h=64, w=96):
    rng = np.random.default_rng(seed)
    images = rng.uniform(0, 1, (b, 3, h, w, 3)).astype(np.float32)
    K = np.tile(np.array([[0.58 * w, 0, w / 2], [0, 1.92 * h, h / 2], [0, 0, 1]], np.float32),
                (b, 1, 1))
    pyramid = tuple(images[:, 0, ::2 ** s, ::2 ** s] for s in (1, 2, 3))
    return Batch(images=images, images_aug=images, K=K, pyramid=pyramid)


def test_warmup_objective_is_the_objective_without_automask():
    cfg = replace(Config(), data=dict(height=64, width=96), loss=dict(automask_warmup_epochs=2))
    warm = methods.get(cfg)
    plain = methods.get(replace(cfg, loss=dict(automask=False, automask_warmup_epochs=0)))
    assert plain.warmup_objective is None and warm.warmup_objective is not None
    batch = _batch()
    variables = warm.model.init(jax.random.key(0), batch, train=False)
    outputs = warm.model.apply(variables, batch, train=False)
    key = jax.random.key(3)
    l_warm, aux_warm = warm.warmup_objective(outputs, batch, key)
    l_plain, _ = plain.objective(outputs, batch, key)
    l_auto, aux_auto = warm.objective(outputs, batch, key)
    np.testing.assert_allclose(float(l_warm), float(l_plain), rtol=1e-6)
    assert float(aux_warm["automask_fraction"]) == 1.0
    # With the automask some pixels go to the identity (random frames: about half).
    assert float(aux_auto["automask_fraction"]) < 0.9
    assert float(l_auto) < float(l_warm)


def test_warmup_flag_validation():
    with pytest.raises(ConfigError, match="--automask_warmup_epochs=-1"):
        validate(replace(Config(), loss=dict(automask_warmup_epochs=-1)))


def _scalars(run_dir, tag):
    from tensorboardX.proto import event_pb2

    out = {}
    for path in glob.glob(f"{run_dir}/tb/*"):
        with open(path, "rb") as f:
            while len(head := f.read(8)) == 8:
                n = struct.unpack("Q", head)[0]
                f.read(4)
                event = event_pb2.Event()
                event.ParseFromString(f.read(n))
                f.read(4)
                for v in event.summary.value:
                    if v.tag == tag:
                        out[event.step] = v.simple_value
    return out


@pytest.mark.slow
def test_loop_switches_after_the_warmup(tmp_path):
    from jaxdepth.training.loop import train

    data = make_dataset(tmp_path / "data")
    cfg = tiny_config(data, tmp_path / "run", loss=dict(automask_warmup_epochs=1))
    steps_per_epoch = len(open(data / "splits" / "train_files.txt").readlines()) // 2
    cfg = replace(cfg, optim=dict(max_steps=steps_per_epoch + 1))
    train(cfg)
    frac = _scalars(tmp_path / "run", "train/automask_fraction")
    assert [frac[s] for s in range(1, steps_per_epoch + 1)] == [1.0] * steps_per_epoch
    assert frac[steps_per_epoch + 1] < 1.0


def test_the_step_compiled_ahead_gives_the_numbers_of_the_jitted_step(tmp_path, capsys):
    """The automask phase's step compiles in a background thread during the warm-up. A run
    resumed at the switch compiles it there, in the jitted call: the losses after the switch
    agree bit for bit, and the full run says where its step was compiled."""
    from jaxdepth.training.loop import train

    data = make_dataset(tmp_path / "data")
    spe = len(open(data / "splits" / "train_files.txt").readlines()) // 2
    cfg = tiny_config(data, tmp_path / "full", loss=dict(automask_warmup_epochs=1),
                      optim=dict(max_steps=spe + 2), run=dict(checkpoint_every=spe))
    full = [loss for _, loss in train(cfg)["history"]]
    assert f"step {spe + 1}: automask on: compiling its train step (" in capsys.readouterr().out
    part = replace(cfg, run=dict(run_dir=str(tmp_path / "part")), optim=dict(max_steps=spe))
    assert [loss for _, loss in train(part)["history"]] == full[:spe]
    resumed = train(replace(part, run=dict(resume=True), optim=dict(max_steps=spe + 2)))
    assert [loss for _, loss in resumed["history"]] == full[spe:]
