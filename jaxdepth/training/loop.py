"""`train(cfg)`: the training loop around the one jitted step.

Resumable (orbax, latest N + best), deterministic (data order and augmentation from
(seed, epoch, index), step noise from fold_in(seed, step)), stops on a non-finite loss keeping
the last good checkpoint, logs scalars and pictures to tensorboard, validates every N steps.
"""
from __future__ import annotations

import bisect
import json
import math
import os
import time

import jax
import numpy as np

from jaxdepth.training import checkpoint as ckpt_lib
from jaxdepth.training import methods, step as step_lib
from jaxdepth.training.config import Config, ConfigError, validate
from jaxdepth.training.datasets import build_loaders
from jaxdepth.training.logging import RunLogger


class TrainingDiverged(RuntimeError):
    """The loss or the gradients became NaN / Inf; the message names the step."""


def maybe_init_distributed(run_cfg):
    """jax.distributed.initialize from flags when more than one process is asked for."""
    if run_cfg.num_processes > 1 and not jax.distributed.is_initialized():
        # CPU processes exchange gradients through gloo (ignored by GPU / TPU backends).
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator_address=run_cfg.coordinator_address,
                                   num_processes=run_cfg.num_processes,
                                   process_id=run_cfg.process_id)


def _progress(total, initial, enabled):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, dynamic_ncols=True,
                desc="train", unit="step")


def inference_variables(state):
    """What the best checkpoint keeps: the network variables, not the optimiser state."""
    return {"params": state["params"], "batch_stats": state["batch_stats"]}


def write_run_files(cfg: Config, flags_text: str | None = None):
    os.makedirs(cfg.run.run_dir, exist_ok=True)
    with open(os.path.join(cfg.run.run_dir, "config.json"), "w") as f:
        f.write(cfg.to_json())
    if flags_text is not None:
        with open(os.path.join(cfg.run.run_dir, "flags.txt"), "w") as f:
            f.write(flags_text)


def prepare_run_dir(cfg: Config, is_main: bool = True):
    """A run_dir holding checkpoints is continued only with --resume and restarted only with
    --overwrite (which deletes them and the old logs); otherwise a ConfigError names both,
    before anything in it is written."""
    run = cfg.run
    if run.resume and run.overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    steps = ckpt_lib.saved_steps(run.run_dir)
    if not steps or run.resume:
        return
    if not run.overwrite:
        raise ConfigError(
            f"--run_dir={run.run_dir} already holds checkpoints (steps {steps[0]}..{steps[-1]}): "
            "pass --resume to continue that run, --overwrite to start over (deletes them "
            "and its tensorboard logs), or choose another --run_dir")
    if is_main:
        ckpt_lib.clear_run(run.run_dir)
        print(f"--overwrite: deleted the checkpoints and logs of {run.run_dir}")


def train(cfg: Config, flags_text: str | None = None) -> dict:
    """Trains `cfg.loss.method`; returns a summary dict (final step, last metrics, run_dir)."""
    cfg = validate(cfg)
    maybe_init_distributed(cfg.run)
    is_main = jax.process_index() == 0
    prepare_run_dir(cfg, is_main)
    if is_main:
        write_run_files(cfg, flags_text)

    loaders = build_loaders(cfg)
    train_loader = loaders.train
    steps_per_epoch = loaders.steps_per_epoch
    total_steps = cfg.optim.num_epochs * steps_per_epoch
    if cfg.optim.max_steps > 0:
        total_steps = min(total_steps, cfg.optim.max_steps)

    mesh = step_lib.make_mesh()
    method = methods.get(cfg)
    optimizer, schedule = method.make_optimizer(cfg, steps_per_epoch)
    global_bs = cfg.optim.batch_size
    # Shapes of one global batch (this process's slice, scaled up), for init and restore.
    local = step_lib.batch_spec(next(iter(train_loader.epoch(0))))
    sample = jax.tree.map(lambda s: jax.ShapeDtypeStruct((global_bs,) + s.shape[1:], s.dtype),
                          local)
    checkpointer = ckpt_lib.Checkpointer(cfg.run.run_dir, keep=cfg.run.keep_checkpoints)
    logger = RunLogger(cfg.run.run_dir, enabled=is_main)

    start_step = 0
    if cfg.run.resume and checkpointer.latest_step() is not None:
        target = step_lib.abstract_state(method.model, optimizer, sample, mesh)
        state, meta = checkpointer.restore(target)
        start_step = int(meta["step"])
        if is_main:
            print(f"resumed from step {start_step} ({checkpointer.run_dir}/checkpoints)")
    else:
        state = step_lib.init_state(method.model, optimizer, jax.random.key(cfg.run.seed),
                                    sample, mesh)
        state = method.load_pretrained(state, cfg)

    # One compiled step per training phase (automask warm-up, frozen teacher, ...).
    phases = method.train_phases(steps_per_epoch)
    phase_fns = [step_lib.make_train_step(model, objective, optimizer, mesh, steps_per_epoch)
                 for _, model, objective in phases]
    phase_starts = [first for first, _, _ in phases]
    key = jax.random.key(cfg.run.seed + 1)

    def meta(step, epoch, metrics=None):
        return {"step": int(step), "epoch": int(epoch), "config": json.loads(cfg.to_json()),
                "metrics": {k: float(v) for k, v in (metrics or {}).items()}}

    bar = _progress(total_steps, start_step, cfg.run.progress and is_main)
    last_metrics, t_last, n_last = {}, time.time(), 0
    history = []  # (step, loss) of this process's run, for callers and tests
    step = start_step
    try:
        while step < total_steps:
            epoch, first = divmod(step, steps_per_epoch)
            for batch in train_loader.epoch(epoch, start=first):
                if step >= total_steps:
                    break
                fn = phase_fns[bisect.bisect_right(phase_starts, step) - 1]
                state, metrics = fn(state, step_lib.put_batch(batch, mesh), key)
                metrics = jax.device_get(metrics)
                step += 1
                if not (math.isfinite(float(metrics["loss"]))
                        and math.isfinite(float(metrics["grad_norm"]))):
                    checkpointer.wait()
                    good = checkpointer.latest_step()
                    raise TrainingDiverged(
                        f"non-finite loss {float(metrics['loss'])} / gradient norm "
                        f"{float(metrics['grad_norm'])} at step {step}; the last good checkpoint "
                        f"is step {good} in {checkpointer.run_dir}/checkpoints (nothing newer "
                        "was saved). Resume with --resume, e.g. with a lower --learning_rate.")
                last_metrics = metrics
                history.append((step, float(metrics["loss"])))
                n_last += 1
                if step % cfg.run.log_every == 0 or step == total_steps:
                    dt = time.time() - t_last
                    ips = n_last * global_bs / max(dt, 1e-9)
                    logger.scalars(step, {**metrics, "lr": float(schedule(step - 1)),
                                          "images_per_s": ips})
                    bar.set_postfix(loss=f"{float(metrics['loss']):.4f}", img_s=f"{ips:.1f}")
                    t_last, n_last = time.time(), 0
                bar.update(1)
                if cfg.run.image_every and step % cfg.run.image_every == 0 and is_main:
                    logger.images(step, method.visualize(state, batch))
                if cfg.run.val_every and step % cfg.run.val_every == 0 and loaders.val is not None \
                        and jax.process_count() == 1:
                    val = method.validate(state, loaders.val, cfg)
                    logger.scalars(step, val, prefix="val")
                    checkpointer.save(step, state, meta(step, epoch, {**metrics, **val}))
                    checkpointer.save_if_best(step, inference_variables(state),
                                              meta(step, epoch, val),
                                              val.get("select", val.get("loss", np.inf)))
                elif step % cfg.run.checkpoint_every == 0:
                    checkpointer.save(step, state, meta(step, epoch, metrics))
        final_epoch = max(step - 1, 0) // steps_per_epoch
        if checkpointer.latest_step() != step:
            checkpointer.save(step, state, meta(step, final_epoch, last_metrics))
        val = {}
        if loaders.val is not None and cfg.run.val_every and jax.process_count() == 1:
            val = method.validate(state, loaders.val, cfg)
            logger.scalars(step, val, prefix="val")
            checkpointer.save_if_best(step, inference_variables(state),
                                      meta(step, final_epoch, val),
                                      val.get("select", val.get("loss", np.inf)))
        checkpointer.wait()
    finally:
        bar.close()
        checkpointer.close()
        logger.close()
    return {"step": step, "run_dir": cfg.run.run_dir, "history": history,
            "metrics": {k: float(v) for k, v in last_metrics.items()}, "val": val}
