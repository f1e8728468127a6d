"""`train(cfg)`: the training loop around the one jitted step.

Resumable (orbax, latest N + best), deterministic (data order and augmentation from
(seed, epoch, index), step noise from fold_in(seed, step)), stops on a non-finite loss keeping
the last good checkpoint, logs scalars and pictures to tensorboard, validates every N steps.
"""
from __future__ import annotations

import bisect
import concurrent.futures
import json
import math
import os
import socket
import sys
import threading
import time

import jax
import numpy as np
from jax._src import distributed  # the client jax.distributed.initialize makes
from tqdm.auto import tqdm

from jaxdepth import kernels, methods
from jaxdepth.config import Config, ConfigError, check_files, validate
from jaxdepth.training import checkpoint as ckpt_lib
from jaxdepth.training import collapse, step as step_lib
from jaxdepth.training.datasets import build_loaders, split_file
from jaxdepth.training.logging import RunLogger, run_header


class TrainingDiverged(RuntimeError):
    """The loss or the gradients became NaN / Inf; the message names the step."""


# Multi-host timeouts (seconds): a peer that never arrives, dies or skips a collective becomes
# an error on the others instead of a hang. The rendezvous waits for every process to start;
# a collective waits for the slowest peer, which may still be compiling its first step (the
# processes compile concurrently, so the wait is their difference, not a whole compile).
INIT_TIMEOUT_S = 300
HEARTBEAT_TIMEOUT_S = 100
SHUTDOWN_TIMEOUT_S = 60
COLLECTIVE_TIMEOUT_S = 600


def _with_collective_timeout(xla_flags: str, seconds: int) -> str:
    """XLA_FLAGS plus the CPU (gloo) collective timeout, unless the user set it already
    (XLA's default is 30 minutes; GPU collectives use NCCL's own watchdog)."""
    if "xla_cpu_collective_timeout_seconds" in xla_flags:
        return xla_flags
    return f"{xla_flags} --xla_cpu_collective_timeout_seconds={int(seconds)}".strip()


# How long a process waits for the others to finish compiling a phase's train step.
COMPILE_BARRIER_TIMEOUT_S = 1800


def compile_together(fn, args, name: str):
    """Multi-process: compiles the jitted `fn` for `args` ahead of time, then waits until every
    process has compiled it; -> the compiled step (the same executable `fn` would run).

    The processes must enter their first collective together: gloo builds its connections
    there and gives up after 30 s when a peer is late, which two compiles on two machines can
    easily differ by. Waiting at a coordination-service barrier, with its own timeout, turns
    that into a wait. A single process calls `fn` as it is."""
    if jax.process_count() == 1:
        return fn
    compiled = fn.lower(*args).compile()
    distributed.global_state.client.wait_at_barrier(
        f"jaxdepth_compiled_{name}", timeout_in_ms=COMPILE_BARRIER_TIMEOUT_S * 1000)
    return compiled


def abstract_args(tree):
    """Shapes, dtypes and shardings of a pytree of arrays: what `lower` needs, so that a compile
    in another thread never reads the (donated) buffers themselves."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding),
                        tree)


def compile_ahead(phase_fns, phases, args):
    """Starts compiling the train steps of `phases` (indices into `phase_fns`, in order) in a
    background thread while the current phase trains; -> {phase: future of its compiled step}.
    A compiled step is the executable a call of the jitted function builds (the same program),
    so the numbers do not change; only the wait at the phase switch shrinks. The thread is a
    daemon: a run that stops early does not wait for a compile it will not use."""
    futures = {p: concurrent.futures.Future() for p in phases}

    def run():
        for p in phases:
            try:
                futures[p].set_result(phase_fns[p].lower(*args).compile())
            except Exception as err:   # re-raised by .result() at the phase switch
                futures[p].set_exception(err)

    threading.Thread(target=run, name="jaxdepth-compile-ahead", daemon=True).start()
    return futures


def _ahead_state(future, since: int) -> str:
    if future is None:
        return "..."
    if future.done():
        return f"(done in the background from step {since})"
    return f"(in the background since step {since}) ..."


def check_coordinator_port(address: str):
    """ConfigError when the coordinator's port is already bound on this machine.

    The coordination service (gRPC) binds with SO_REUSEPORT, so a second coordinator on a
    busy port starts without error and the kernel splits the connecting processes between
    the two: processes of different runs pair up and wait on each other's collectives. A
    plain bind, which SO_REUSEPORT does not excuse, shows whether anything holds the port
    (typically the processes of an earlier run that are still alive)."""
    try:
        port = int(address.rsplit(":", 1)[1])
    except (IndexError, ValueError):
        raise ConfigError(f"--coordinator_address={address}: expected HOST:PORT") from None
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind(("", port))
        except OSError as e:
            raise ConfigError(
                f"--coordinator_address={address}: port {port} is in use on this machine "
                f"({e.strerror}); another run's coordinator (or its leftover processes) would "
                "take this run's processes. End that run or choose another port") from None


def maybe_init_distributed(run_cfg):
    """jax.distributed.initialize from flags when more than one process is asked for, with
    timeouts on the rendezvous, the heartbeat, the shutdown barrier and (CPU) every
    collective."""
    if run_cfg.num_processes > 1 and not jax.distributed.is_initialized():
        # Read when the backend starts, which jax.distributed.initialize must precede.
        os.environ["XLA_FLAGS"] = _with_collective_timeout(os.environ.get("XLA_FLAGS", ""),
                                                           COLLECTIVE_TIMEOUT_S)
        # (an empty address leaves it to jax's cluster detection, e.g. SLURM)
        if run_cfg.process_id == 0 and run_cfg.coordinator_address:
            check_coordinator_port(run_cfg.coordinator_address)
        # CPU processes exchange gradients through gloo (ignored by GPU / TPU backends).
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        # No persistent compilation cache: only process 0 writes it, under a key that holds the
        # process index, so in a rerun process 0 runs a step loaded from the cache and the
        # others a fresh compile of it, and their all-reduces do not pair up (a deadlock on
        # gloo, measured on jax 0.12 / CPU).
        jax.config.update("jax_enable_compilation_cache", False)
        jax.distributed.initialize(coordinator_address=run_cfg.coordinator_address,
                                   num_processes=run_cfg.num_processes,
                                   process_id=run_cfg.process_id,
                                   initialization_timeout=INIT_TIMEOUT_S,
                                   heartbeat_timeout_seconds=HEARTBEAT_TIMEOUT_S,
                                   shutdown_timeout_seconds=SHUTDOWN_TIMEOUT_S)


def compilation_cache_dir(setting: str, current: str = "", environ=os.environ) -> str:
    """The folder `--compilation_cache` names ("" = off): auto -> the folder jax already has
    (`current`: $JAX_COMPILATION_CACHE_DIR or set by the caller), else
    $XDG_CACHE_HOME/jaxdepth/xla, else ~/.cache/jaxdepth/xla."""
    if setting in ("", "off", "false", "none"):
        return ""
    if setting != "auto":
        return os.path.expanduser(setting)
    if current:
        return current
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxdepth", "xla")


def use_compilation_cache(run_cfg) -> str:
    """Turns jax's persistent compilation cache on in `compilation_cache_dir` (single-process
    runs; `maybe_init_distributed` keeps it off with several) -> the folder, "" when off.

    A cached executable is the program a fresh compile would give, so numbers do not change;
    only compiles of at least a second are stored. A folder that cannot be created turns
    the cache off with a warning rather than stopping the run."""
    path = compilation_cache_dir(run_cfg.compilation_cache,
                                 jax.config.jax_compilation_cache_dir or "")
    if not path or jax.process_count() > 1:
        jax.config.update("jax_enable_compilation_cache", False)
        return ""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        print(f"warning: --compilation_cache={path}: {e.strerror}; compiling without a "
              "persistent cache", file=sys.stderr)
        jax.config.update("jax_enable_compilation_cache", False)
        return ""
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path


def _bar_label(watch: collapse.CollapseWatch) -> str:
    """The progress bar's name: "train", marked while the depth is collapsed."""
    return "train [depth collapsed]" if watch.collapsed else "train"


def _progress(total, initial, enabled):
    return tqdm(total=total, initial=initial, disable=not enabled, dynamic_ncols=True,
                desc="train", unit="step")


def inference_variables(state):
    """What the best checkpoint keeps: the network variables, not the optimiser state."""
    return {"params": state["params"], "batch_stats": state["batch_stats"]}


def process_local(tree):
    """A replicated global pytree -> single-device copies of this process's replica: what
    process 0 alone may compute with (pictures) without entering a collective that the
    other processes never join."""
    if jax.process_count() == 1:
        return tree
    return jax.tree.map(lambda x: x.addressable_data(0) if isinstance(x, jax.Array) else x,
                        tree)


def pretrained_state(method, state, cfg: Config):
    """`method.load_pretrained` on a freshly initialised state, given the trained run the
    method learns from (`Method.teacher_checkpoint`: self-teaching's teacher), which is
    restored here, where checkpoints are read."""
    path = method.teacher_checkpoint(cfg)
    teacher = ckpt_lib.load_trained(path) if path else None
    return method.load_pretrained(state, cfg, teacher)


def _say(bar, message: str):
    """One line to the log (stdout) that does not tear the progress bar."""
    if bar.disable:
        print(message, flush=True)
    else:
        bar.write(message)


def write_run_files(cfg: Config, flags_text: str | None = None):
    os.makedirs(cfg.run.run_dir, exist_ok=True)
    with open(os.path.join(cfg.run.run_dir, "config.json"), "w") as f:
        f.write(cfg.to_json())
    if flags_text is not None:
        with open(os.path.join(cfg.run.run_dir, "flags.txt"), "w") as f:
            f.write(flags_text)


# The settings that shape the network and its train state: a resumed run keeps them (another
# value restores into the wrong structure, or silently means another model).
RESUME_FIXED = (("loss", "method"), ("model", "num_layers"), ("model", "pose_num_layers"),
                ("model", "scales"), ("model", "pose_source"), ("data", "height"),
                ("data", "width"), ("data", "frame_ids"), ("vdn", "prior"),
                ("vdn", "num_pseudo_inputs"), ("vdn", "num_bins"), ("planes", "input_channels"),
                ("multiframe", "num_depth_bins"))


def _flag_value(v) -> str:
    return ",".join(map(str, v)) if isinstance(v, (list, tuple)) else str(v)


def check_resume_config(cfg: Config):
    """ConfigError naming every RESUME_FIXED setting in which `cfg` differs from the run's
    config.json (nothing to compare when there is none)."""
    path = os.path.join(cfg.run.run_dir, "config.json")
    try:
        with open(path) as f:
            saved = json.load(f)
    except (OSError, ValueError):
        return
    new = json.loads(cfg.to_json())
    diffs = [f"--{field}={_flag_value(new[sec][field])} (the run has "
             f"{_flag_value(saved[sec][field])})"
             for sec, field in RESUME_FIXED
             if field in saved.get(sec, {}) and saved[sec][field] != new[sec][field]]
    if diffs:
        raise ConfigError(f"--resume: {', '.join(diffs)} differ from {path}; a resumed run keeps "
                          "its method and network: drop these flags, or train into another "
                          "--run_dir")


def check_run_dir(cfg: Config) -> list[int]:
    """Refuses a run_dir / --resume / --overwrite combination (ConfigError) before anything is
    built or written; returns the run_dir's saved steps. A run_dir holding checkpoints is
    continued only with --resume (with the same method and network) and restarted only with
    --overwrite; --resume needs a checkpoint to continue from."""
    run = cfg.run
    if run.resume and run.overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    steps = ckpt_lib.saved_steps(run.run_dir)
    if run.resume:
        if not ckpt_lib.saved_steps(run.run_dir, subs=("checkpoints",)):
            raise ConfigError(f"--resume: {os.path.join(run.run_dir, 'checkpoints')} holds no "
                              "checkpoint to continue from; start without --resume")
        check_resume_config(cfg)
    elif steps and not run.overwrite:
        raise ConfigError(
            f"--run_dir={run.run_dir} already holds checkpoints (steps {steps[0]}..{steps[-1]}): "
            "pass --resume to continue that run, --overwrite to start over (deletes them "
            "and its tensorboard logs), or choose another --run_dir")
    return steps


def prepare_run_dir(cfg: Config, is_main: bool = True):
    """`check_run_dir`, then --overwrite deletes the old run's checkpoints and logs. `train`
    calls it only once the new run has built its data and compiled its first step, so a typo
    in a flag never costs the old run."""
    steps = check_run_dir(cfg)
    if steps and cfg.run.overwrite and is_main:
        ckpt_lib.clear_run(cfg.run.run_dir)
        print(f"--overwrite: deleted the checkpoints and logs of {cfg.run.run_dir}")


def commit_run_dir(cfg: Config, flags_text, is_main: bool, corrupt_steps=()):
    """The new run takes over its run_dir: --overwrite deletes the old run, steps that --resume
    found corrupt are set aside (``<step>.corrupt``), config.json / flags.txt are written.
    -> (Checkpointer, RunLogger)."""
    prepare_run_dir(cfg, is_main)
    if is_main:
        for step in corrupt_steps:
            ckpt_lib.set_aside(os.path.join(cfg.run.run_dir, "checkpoints"), step, "corrupt")
        write_run_files(cfg, flags_text)
    return (ckpt_lib.Checkpointer(cfg.run.run_dir, keep=cfg.run.keep_checkpoints),
            RunLogger(cfg.run.run_dir, enabled=is_main))


def check_step_finite(metrics, step: int, checkpointer):
    """The NaN guard, after each step: TrainingDiverged when its loss or gradient norm is not
    finite.

    A state is good when its own loss and gradient are finite. Step s computes them on the
    state step s-1 produced, so a checkpoint saved at s-1 is proven good only by a finite step
    s; a non-finite step s sets that checkpoint aside (``<s-1>.nonfinite``: finite numbers,
    possibly already blown up, whose --resume would diverge at once) and names the newest
    remaining one, every one of which was followed by a finite step."""
    loss, grad_norm = float(metrics["loss"]), float(metrics["grad_norm"])
    if math.isfinite(loss) and math.isfinite(grad_norm):
        return
    moved = checkpointer.discard(step - 1, "nonfinite")
    good = checkpointer.latest_step()
    where = f"{checkpointer.run_dir}/checkpoints"
    head = f"non-finite loss {loss} / gradient norm {grad_norm} at step {step}"
    note = (f" (the state of step {step - 1} gave it; its checkpoint was moved to "
            f"{moved[0]})" if moved else "")
    if good is None:
        raise TrainingDiverged(
            f"{head}; no good checkpoint was saved before it{note}, so there is nothing to "
            "resume: start the run over, e.g. with a lower --learning_rate.")
    raise TrainingDiverged(
        f"{head}; the last good checkpoint is step {good} in {where}{note}. Resume with "
        "--resume, e.g. with a lower --learning_rate.")


def train(cfg: Config, flags_text: str | None = None) -> dict:
    """Trains `cfg.loss.method`; returns a summary dict (final step, last metrics, run_dir)."""
    cfg = check_files(validate(cfg))   # every file a flag names, before any work
    maybe_init_distributed(cfg.run)
    compile_cache = use_compilation_cache(cfg.run)
    is_main = jax.process_index() == 0
    # Bad flag combinations fail here; the run_dir itself changes only in commit_run_dir, once
    # the data is built and the first step has compiled and run.
    check_run_dir(cfg)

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
    start_step, corrupt = 0, []
    if cfg.run.resume:  # check_run_dir made sure there is a checkpoint
        target = step_lib.abstract_state(method.model, optimizer, sample, mesh)
        state, meta, skipped = ckpt_lib.resume_state(cfg.run.run_dir, target)
        start_step, corrupt = int(meta["step"]), [s for s, _ in skipped]
        if is_main:
            for s, reason in skipped:
                print(f"warning: {reason}; resuming from an older step (step {s} is moved to "
                      f"{s}.corrupt)", file=sys.stderr)
            print(f"resumed from step {start_step} "
                  f"({os.path.abspath(cfg.run.run_dir)}/checkpoints)")
    else:
        state = step_lib.init_state(method.model, optimizer, jax.random.key(cfg.run.seed),
                                    sample, mesh)
        state = pretrained_state(method, state, cfg)

    # One compiled step per training phase (automask warm-up, frozen teacher, ...).
    phases = method.train_phases(steps_per_epoch)
    # Each objective also reports the collapse statistics of its disparity (stop_gradient,
    # outside the loss: the same loss and gradients).
    conv_kernel = cfg.model.conv_weight_grad == "kernel"
    phase_fns = [step_lib.make_train_step(
        model, collapse.with_disparity_stats(objective, cfg.model.min_depth, cfg.model.max_depth),
        optimizer, mesh, steps_per_epoch, conv_weight_grad=conv_kernel)
        for _, model, objective in phases]
    phase_starts = [first for first, _, _ in phases]
    labels = method.phase_labels(phase_starts, steps_per_epoch)
    key = jax.random.key(cfg.run.seed + 1)
    if is_main:
        print(run_header(cfg, split_path=split_file(cfg, "train"),
                         samples=len(getattr(train_loader, "dataset", ())) or
                         steps_per_epoch * global_bs,  # (a loader wrapper: whole batches)
                         steps_per_epoch=steps_per_epoch,
                         total_steps=total_steps, start_step=start_step, devices=jax.devices(),
                         process_count=jax.process_count(),
                         phases=list(zip(phase_starts, labels)),
                         compile_cache=compile_cache), flush=True)
        if conv_kernel and not kernels.load():
            print(f"warning: --conv_weight_grad=kernel: {kernels.load_error()}; the "
                  "convolutions' kernel gradient is XLA's", file=sys.stderr)

    def meta(step, epoch, metrics=None):
        return {"step": int(step), "epoch": int(epoch), "config": json.loads(cfg.to_json()),
                "metrics": {k: float(v) for k, v in (metrics or {}).items()}}

    bar = _progress(total_steps, start_step, cfg.run.progress and is_main)
    # images/s counts steps that ran a compiled step: a step that compiled (the first of each
    # phase in this process) restarts the clock instead.
    last_metrics, t_last, n_last = {}, time.time(), 0
    compiled, watch = set(), collapse.CollapseWatch(method.collapse_hint())
    # Single process: once the first step has run, the later phases' steps compile in a
    # thread while this phase trains (several processes compile each at its switch, together).
    ahead, ahead_from = {}, 0
    history = []  # (step, loss) of this process's run, for callers and tests
    step = start_step
    checkpointer = logger = None  # created by commit_run_dir
    try:
        while step < total_steps:
            epoch, first = divmod(step, steps_per_epoch)
            for batch in train_loader.epoch(epoch, start=first):
                if step >= total_steps:
                    break
                phase = bisect.bisect_right(phase_starts, step) - 1
                fn, compiling = phase_fns[phase], phase not in compiled
                if compiling:
                    t_compile = time.time()
                    bar.set_description_str(f"train: compiling ({labels[phase]})")
                    if is_main and step > start_step:  # the header announced the first one
                        _say(bar, f"step {step + 1}: {labels[phase]}: compiling its train step "
                                  + _ahead_state(ahead.get(phase), ahead_from))
                device_batch = step_lib.put_batch(batch, mesh)
                if compiling and phase in ahead:
                    fn = phase_fns[phase] = ahead.pop(phase).result()
                elif compiling:
                    fn = phase_fns[phase] = compile_together(fn, (state, device_batch, key),
                                                             f"phase{phase}")
                state, metrics = fn(state, device_batch, key)
                metrics = jax.device_get(metrics)
                step += 1
                if checkpointer is None:  # the first step compiled and ran
                    checkpointer, logger = commit_run_dir(cfg, flags_text, is_main, corrupt)
                check_step_finite(metrics, step, checkpointer)
                if compiling:
                    compiled.add(phase)
                    later = [p for p in range(phase + 1, len(phase_starts))
                             if p not in compiled and phase_starts[p] < total_steps]
                    if later and not ahead and jax.process_count() == 1:
                        ahead = compile_ahead(phase_fns, later,
                                              abstract_args((state, device_batch, key)))
                        ahead_from = step
                    bar.set_description_str(_bar_label(watch))
                    if is_main:
                        _say(bar, f"step {step}: compiled and ran in "
                                  f"{time.time() - t_compile:.1f} s ({labels[phase]})")
                    t_last, n_last = time.time(), -1  # this step is not timed
                last_metrics = metrics
                history.append((step, float(metrics["loss"])))
                n_last += 1
                if step % cfg.run.log_every == 0 or step == total_steps:
                    dt = time.time() - t_last
                    # None when every step since the last log compiled: no rate to report.
                    ips = n_last * global_bs / max(dt, 1e-9) if n_last > 0 else None
                    logger.scalars(step, {**metrics, "lr": float(schedule(step - 1)),
                                          **({"images_per_s": ips} if ips is not None else {})})
                    bar.set_postfix(loss=f"{float(metrics['loss']):.4f}",
                                    img_s="-" if ips is None else f"{ips:.1f}")
                    t_last, n_last = time.time(), 0
                    # a collapse is said once, and so is a recovery from it
                    said = watch.update(step, metrics)
                    if said is not None:
                        bar.set_description_str(_bar_label(watch))
                        if is_main:
                            _say(bar, said)
                            logger.text(step, "warnings/collapse", said)
                bar.update(1)
                if cfg.run.image_every and step % cfg.run.image_every == 0 and is_main:
                    logger.images(step, method.visualize(
                        process_local(inference_variables(state)), batch))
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
        if checkpointer is None:  # no step left to run (a finished run resumed)
            checkpointer, logger = commit_run_dir(cfg, flags_text, is_main, corrupt)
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
        if checkpointer is not None:  # orbax's save threads end here, also on an error
            checkpointer.close()
        if logger is not None:
            logger.close()
    return {"step": step, "run_dir": cfg.run.run_dir, "history": history,
            "metrics": {k: float(v) for k, v in last_metrics.items()}, "val": val}
