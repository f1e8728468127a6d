"""The training system end to end on tiny synthetic data: loss goes down, exact resume,
bit-identical reruns, NaN stop with the last good checkpoint, sharded == single-device."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from jaxdepth.training import checkpoint as ckpt_lib, datasets, loop
from jaxdepth.config import ConfigError, replace

from training_fixtures import REPO, make_dataset, subprocess_env, tiny_config


@pytest.fixture(scope="session")
def data_root(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("synthetic"))


def _losses(summary):
    return [loss for _, loss in summary["history"]]


@pytest.mark.usefixtures("full_xla")    # 50 steps: 82 s at -O3 against 123 s at -O0
def test_fifty_steps_lower_the_loss(data_root, tmp_path):
    cfg = tiny_config(data_root, tmp_path / "run", optim=dict(max_steps=50, batch_size=2,
                                                               num_epochs=50,
                                                               scheduler_step_size=40))
    summary = loop.train(cfg)
    losses = np.array(_losses(summary))
    assert summary["step"] == 50 and len(losses) == 50
    assert np.all(np.isfinite(losses))
    first, last = losses[:10].mean(), losses[-10:].mean()
    assert last < 0.9 * first, (first, last)
    # the run directory has what a user looks for
    run = tmp_path / "run"
    assert json.loads((run / "config.json").read_text())["optim"]["max_steps"] == 50
    assert any(f.startswith("events") for f in os.listdir(run / "tb"))


@pytest.mark.usefixtures("full_xla")    # 18 steps: 87 s at -O3 against 100 s at -O0
def test_resume_continues_exactly_and_reruns_are_bit_identical(data_root, tmp_path):
    full = tiny_config(data_root, tmp_path / "full",
                       optim=dict(max_steps=6, batch_size=2, num_epochs=50,
                                  scheduler_step_size=40),
                       run=dict(run_dir=str(tmp_path / "full"), checkpoint_every=3,
                                log_every=1, image_every=0, val_every=0, progress=False))
    a = _losses(loop.train(full))
    again = _losses(loop.train(replace(full, run=dict(run_dir=str(tmp_path / "again")))))
    assert a == again  # bit-identical on CPU: same seed, data and device count

    part = replace(full, run=dict(run_dir=str(tmp_path / "part")),
                   optim=dict(max_steps=3))
    first = _losses(loop.train(part))
    resumed = loop.train(replace(part, run=dict(resume=True), optim=dict(max_steps=6)))
    assert first == a[:3]
    assert [s for s, _ in resumed["history"]] == [4, 5, 6]
    assert _losses(resumed) == a[3:]

    # a fresh run into a run_dir with checkpoints is refused before anything is written
    run_dir = tmp_path / "part"
    before = ckpt_lib.saved_steps(str(run_dir))
    assert before and before[-1] == 6
    config_json = (run_dir / "config.json").read_text()
    with pytest.raises(ConfigError, match=r"steps \d+\.\.6.*--resume.*--overwrite"):
        loop.train(part)
    assert ckpt_lib.saved_steps(str(run_dir)) == before
    assert (run_dir / "config.json").read_text() == config_json


def test_overwrite_deletes_the_old_checkpoints_and_excludes_resume(tmp_path):
    """Step folders (digits only) count; orbax's temporary folders and files do not."""
    run_dir = tmp_path / "run"
    for sub, names in (("checkpoints", ["200", "300", "400.orbax-checkpoint-tmp-1"]),
                       ("best", ["300"])):
        for n in names:
            (run_dir / sub / n).mkdir(parents=True)
    (run_dir / "checkpoints" / "17").write_text("a file, not a step")
    (run_dir / "tb").mkdir()
    assert ckpt_lib.saved_steps(str(run_dir)) == [200, 300]
    cfg = tiny_config(tmp_path, run_dir)
    with pytest.raises(ConfigError, match="exclude each other"):
        loop.prepare_run_dir(replace(cfg, run=dict(resume=True, overwrite=True)))
    loop.prepare_run_dir(replace(cfg, run=dict(resume=True)))  # continues: nothing deleted
    assert ckpt_lib.saved_steps(str(run_dir)) == [200, 300]
    loop.prepare_run_dir(replace(cfg, run=dict(overwrite=True)))
    assert ckpt_lib.saved_steps(str(run_dir)) == []
    assert not any((run_dir / d).exists() for d in ("checkpoints", "best", "tb"))
    loop.prepare_run_dir(cfg)  # an empty run_dir needs neither flag


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(data_root, tmp_path, monkeypatch):
    real = datasets.build_loaders

    class Poisoned:
        """Yields the real batches, with NaN images from global step 4 on."""

        def __init__(self, loader, spe):
            self.loader, self.spe = loader, spe

        def epoch(self, epoch, start=0):
            for i, b in enumerate(self.loader.epoch(epoch, start=start)):
                if epoch * self.spe + start + i + 1 >= 4:
                    b = b._replace(images=np.full_like(b.images, np.nan))
                yield b

    def poisoned(cfg):
        ld = real(cfg)
        return ld._replace(train=Poisoned(ld.train, ld.steps_per_epoch))

    monkeypatch.setattr(loop, "build_loaders", poisoned)
    cfg = tiny_config(data_root, tmp_path / "nan",
                      optim=dict(max_steps=10, batch_size=2, num_epochs=50,
                                 scheduler_step_size=40),
                      run=dict(run_dir=str(tmp_path / "nan"), checkpoint_every=2, log_every=1,
                               image_every=0, val_every=0, progress=False))
    with pytest.raises(loop.TrainingDiverged, match=r"at step 4.*last good checkpoint is step 2"):
        loop.train(cfg)
    steps = sorted(int(d) for d in os.listdir(tmp_path / "nan" / "checkpoints") if d.isdigit())
    assert steps == [2]
    # the kept checkpoint is finite and resumable
    from jaxdepth.evaluation.model import load_checkpoint

    _, _, variables = load_checkpoint(str(tmp_path / "nan"))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(variables))



@pytest.mark.slow
@pytest.mark.usefixtures("full_xla")    # the comparison is with the users' -O3
@pytest.mark.parametrize("loss", [dict(method="monodepth2"), dict(method="vdn")])
def test_initialisation_at_llvm_o1_gives_the_default_compiles_bits(data_root, loss):
    """init_state compiles at -O1 for speed; the state must be bit for bit the -O3 one."""
    import optax

    from jaxdepth import methods
    from jaxdepth.training import step as S

    cfg = tiny_config(data_root, "/tmp/unused", loss=loss)
    batch = next(iter(datasets.build_loaders(cfg).train.epoch(0)))
    m = methods.get(cfg)
    opt = optax.adam(1e-4)
    init = S._state_init_fn(m.model, opt)
    spec = S.batch_spec(batch)
    fast = S.init_state(m.model, opt, jax.random.key(3), batch)
    default = jax.jit(lambda k: init(k, S._zeros_like_spec(spec)))(jax.random.key(3))
    leaves = jax.tree_util.tree_leaves_with_path(default)
    assert len(leaves) > 100
    for (path, a), b in zip(leaves, jax.tree.leaves(fast)):
        assert np.array_equal(np.asarray(a), np.asarray(b)), jax.tree_util.keystr(path)


SHARDED = textwrap.dedent("""
    import sys
    import jax
    jax.config.update("jax_num_cpu_devices", 4)
    # float64 activations: in float32 the two reduction orders differ by float noise that
    # BatchNorm's backward pass amplifies in the tiny pose gradients at initialisation
    # (~0.5 % of the gradient norm); in float64 the comparison can be tight.
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import optax
    sys.path.insert(0, {tests!r})
    from training_fixtures import tiny_config
    from jaxdepth.training import datasets, step as S
    from jaxdepth import methods
    assert jax.device_count() == 4, jax.devices()
    cfg = tiny_config({root!r}, "/tmp/unused", optim=dict(batch_size=4))
    ld = datasets.build_loaders(cfg)
    batch = next(iter(ld.train.epoch(0)))
    batch = jax.tree.map(lambda x: x.astype(np.float64) if x.dtype == np.float32 else x, batch)
    m = methods.get(cfg)
    # Plain SGD with rate 1: the parameter change is minus the (all-reduced) gradient.
    opt = optax.sgd(1.0)
    out = {{}}
    for name, devs in (("one", jax.devices()[:1]), ("four", jax.devices())):
        mesh = S.make_mesh(devs)
        state = S.init_state(m.model, opt, jax.random.key(0), batch, mesh)
        p0 = jax.device_get(state["params"])
        fn = S.make_train_step(m.model, m.objective, opt, mesh)
        state, met = fn(state, S.put_batch(batch, mesh), jax.random.key(1))
        assert len(state["params"]["depth"]["encoder"]["conv1"]["kernel"].sharding.device_set) == len(devs)
        out[name] = (float(met["loss"]), jax.device_get(state["params"]),
                     jax.device_get(state["batch_stats"]), p0)
        print(name, float(met["loss"]), len(mesh.devices.ravel()))
    (l1, q1, b1, p0), (l4, q4, b4, _) = out["one"], out["four"]
    np.testing.assert_allclose(l4, l1, rtol=1e-12)
    for a, b in zip(jax.tree.leaves(b1), jax.tree.leaves(b4)):
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-14)
    # updated float32 parameters: equal up to float32 rounding of p - g, i.e. an ulp of the
    # leaf's largest magnitude before or after the step (a zero-initialised leaf is -g after
    # it, and its float32 rounding may flip one ulp between the two reduction orders)
    for a, b, p in zip(jax.tree.leaves(q1), jax.tree.leaves(q4), jax.tree.leaves(p0)):
        scale = max(np.abs(p).max(), np.abs(a).max())
        np.testing.assert_allclose(b, a, rtol=0, atol=2 * np.spacing(scale))
    changed = sum(int(np.sum(a != p)) for a, p in zip(jax.tree.leaves(q1), jax.tree.leaves(p0)))
    assert changed > 0
    print("SHARDED_OK")
""")


def test_sharded_step_equals_single_device_step(data_root):
    code = SHARDED.format(tests=str(REPO / "tests"), root=str(data_root))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=subprocess_env(), timeout=900)
    assert "SHARDED_OK" in res.stdout, res.stdout[-3000:] + res.stderr[-3000:]
