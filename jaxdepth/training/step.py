"""Train state and the one jitted, sharded train step (the optimiser is the method's:
`jaxdepth.methods.make_optimizer` by default).

The state is a plain dict pytree ``{params, batch_stats, opt_state, step}``. Data parallelism is
the sharding of that one function: the batch is split over the ``data`` axis of a mesh spanning
all devices, the state is replicated, and XLA inserts the gradient all-reduce; BatchNorm
statistics are means over the sharded batch axis and so are global (synchronised BN).
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import NamedSharding, PartitionSpec as P

from jaxdepth import kernels
from jaxdepth.models.layers import AUGMENT_RNG


# The initialisation runs once and is mostly random-number fusions (~1000 for two ResNet-18s):
# LLVM's -O1 compiles it ~2.7x faster than the default -O3 and gives the same bits (tested).
INIT_COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}


def make_mesh(devices=None):
    """A 1-D ``data`` mesh over all (global) devices."""
    devices = jax.devices() if devices is None else devices
    return jax.sharding.Mesh(np.asarray(devices), ("data",),
                             axis_types=(jax.sharding.AxisType.Auto,))


def shardings(mesh):
    """(replicated, batch-sharded) NamedShardings of the mesh."""
    return NamedSharding(mesh, P()), NamedSharding(mesh, P("data"))


def batch_spec(batch):
    """ShapeDtypeStructs of a (numpy or device) batch: what initialisation needs."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), batch)


def _state_init_fn(model, optimizer):
    def init(key, batch):
        variables = model.init(key, batch, train=False)
        params = variables["params"]
        return {"params": params, "batch_stats": variables.get("batch_stats", {}),
                "opt_state": optimizer.init(params), "step": jnp.zeros((), jnp.int32)}

    return init


def _zeros_like_spec(spec):
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), spec)


def init_state(model, optimizer, key, sample_batch, mesh=None):
    """Initialises params / batch_stats / Adam state (replicated on the mesh if given).

    sample_batch: a Batch (arrays or `batch_spec`); only shapes and dtypes are used.
    """
    spec = batch_spec(sample_batch)
    out = shardings(mesh)[0] if mesh is not None else None
    init = _state_init_fn(model, optimizer)
    fn = jax.jit(lambda k: init(k, _zeros_like_spec(spec)), out_shardings=out)
    return fn.lower(key).compile(compiler_options=INIT_COMPILER_OPTIONS)(key)



def abstract_state(model, optimizer, sample_batch, mesh=None):
    """Shapes / dtypes (/ shardings) of the state, the target for restoring checkpoints."""
    tree = jax.eval_shape(_state_init_fn(model, optimizer), jax.random.key(0),
                          batch_spec(sample_batch))
    if mesh is None:
        return tree
    repl = shardings(mesh)[0]
    return jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=repl), tree)


def make_train_step(model, objective: Callable, optimizer, mesh=None,
                    steps_per_epoch: int = 0, conv_weight_grad: bool = False):
    """Returns ``step(state, batch, key) -> (state, metrics)``, jitted, state donated.

    objective(outputs, batch, key) -> (loss, aux scalars); `outputs` is what
    ``model.apply(variables, batch, train=True)`` returns (models read the fields they need:
    ``images_aug``, ``K``, ``superpixels`` ...). The key is folded with the
    step counter inside, so the same seed gives the same noise at the same step; the
    objective gets it, and so does the network as its AUGMENT_RNG stream (ManyDepth's
    lookup augmentation; a network that draws nothing compiles to the same step).
    An objective with ``needs_epoch`` (G2S's epoch-dependent weight) is also given
    ``epoch = step // steps_per_epoch`` (traced: one compiled step for all epochs), and one
    with ``needs_progress`` (VDN's KL warm-up) ``progress = (step + 1) / steps_per_epoch``,
    the epochs done after this update (a traced float). conv_weight_grad: the convolutions'
    kernel gradients from `jaxdepth.kernels` (--conv_weight_grad=kernel; XLA's when it
    cannot be built), set for this step's trace only.
    """
    needs_epoch = getattr(objective, "needs_epoch", False)
    needs_progress = getattr(objective, "needs_progress", False)
    if (needs_epoch or needs_progress) and steps_per_epoch < 1:
        raise ValueError("make_train_step: the objective needs the epoch; give steps_per_epoch")

    def step(state, batch, key):
        with kernels.use_conv_weight_grad(conv_weight_grad):
            return traced_step(state, batch, key)

    def traced_step(state, batch, key):
        epoch = {"epoch": state["step"] // steps_per_epoch} if needs_epoch else {}
        if needs_progress:
            epoch["progress"] = (state["step"] + 1) / steps_per_epoch
        key = jax.random.fold_in(key, state["step"])

        def loss_fn(params):
            outputs, new_vars = model.apply(
                {"params": params, "batch_stats": state["batch_stats"]},
                batch, train=True, mutable=["batch_stats"], rngs={AUGMENT_RNG: key})
            loss, aux = objective(outputs, batch, key, **epoch)
            return loss, (aux, new_vars["batch_stats"])

        (loss, (aux, batch_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state["params"])
        updates, opt_state = optimizer.update(grads, state["opt_state"], state["params"])
        params = optax.apply_updates(state["params"], updates)
        new_state = {"params": params, "batch_stats": batch_stats, "opt_state": opt_state,
                     "step": state["step"] + 1}
        metrics = {"loss": loss, "grad_norm": optax.global_norm(grads), **aux}
        return new_state, metrics

    if mesh is None:
        return jax.jit(step, donate_argnums=(0,))
    repl, data = shardings(mesh)
    return jax.jit(step, donate_argnums=(0,), in_shardings=(repl, data, repl),
                   out_shardings=(repl, repl))


def put_batch(batch, mesh=None):
    """Host numpy Batch -> device arrays, sharded over the ``data`` axis when a mesh is given.

    Multi-host: each process passes its local slice; the global array is assembled with
    `jax.make_array_from_process_local_data`.
    """
    if mesh is None:
        return jax.tree.map(jnp.asarray, batch)
    _, data = shardings(mesh)
    if jax.process_count() > 1:
        return jax.tree.map(lambda x: jax.make_array_from_process_local_data(data, np.asarray(x)),
                            batch)
    return jax.device_put(batch, data)
