"""Training methods, chosen once at set-up by ``--method``: a network, its objective, and how
to predict, validate and visualise with it. Variants are separate `Method` subclasses
registered here, never branches inside one loss.

A method module adds itself with ``@register("name")`` on a `Method` subclass and is imported
by `get` (see `_MODULES`), so adding a method touches one line here.
"""
from __future__ import annotations

import importlib
from typing import Dict

import jax
import jax.numpy as jnp
import numpy as np

from jaxdepth import geometry, metrics, photometric
from jaxdepth.models.monodepth2_net import Monodepth2Net
from jaxdepth.objectives import monodepth2 as md2
from jaxdepth.objectives import scale as scale_terms
from jaxdepth.config import Config, ConfigError, replace
from jaxdepth.training.logging import colormap

_REGISTRY: Dict[str, type] = {}
# modules that register further methods (imported on demand by `get`)
_MODULES: Dict[str, str] = {
    "vdn": "jaxdepth.methods.vdn",
    "photometric_uncertainty": "jaxdepth.methods.vdn",
    "discrete": "jaxdepth.methods.vdn",
    "self_teaching": "jaxdepth.methods.vdn",
    "planes": "jaxdepth.methods.planes",
    "manydepth": "jaxdepth.methods.manydepth",
}


def register(name: str):
    def deco(cls):
        _REGISTRY[name] = cls
        cls.name = name
        return cls

    return deco


@register("monodepth2")
class Method:
    """Monodepth2 (and the base of the other methods).

    Subclasses override `build_model`, `build_objective` and, when their outputs differ,
    `_predict_fn` (eval-mode outputs as a dict with at least 'disp' and 'depth',
    optionally 'uncertainty') and `_visualize_fn`.
    """

    name = "monodepth2"

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.model = self.build_model(cfg)
        # Metric-scale terms (velocity / GPS) add to any method's objective, chosen here once.
        self.objective = scale_terms.with_scale_terms(self.build_objective(cfg), cfg)
        # The automask warm-up trains first with the same objective minus the automask.
        self.warmup_objective = None
        if cfg.loss.automask and cfg.loss.automask_warmup_epochs > 0:
            plain = replace(cfg, loss=dict(automask=False))
            self.warmup_objective = scale_terms.with_scale_terms(self.build_objective(plain), plain)
        self._predict = jax.jit(self._predict_fn)
        self._visualize = jax.jit(self._visualize_fn)

    # -- what subclasses change
    def build_model(self, cfg: Config):
        m = cfg.model
        return Monodepth2Net(frame_ids=tuple(cfg.data.frame_ids), num_layers=m.num_layers,
                             pose_num_layers=m.pose_num_layers, scales=tuple(m.scales),
                             pose_net=m.pose_source == "net", head_bias=init_depth_bias(cfg))

    def build_objective(self, cfg: Config):
        return md2.make_objective(cfg)

    def make_optimizer(self, cfg: Config, steps_per_epoch: int):
        """(optax optimiser, learning-rate schedule); Adam with the step decay by default."""
        from jaxdepth.training.step import make_optimizer

        return make_optimizer(cfg, steps_per_epoch)

    def train_phases(self, steps_per_epoch: int):
        """[(first_step, model, objective)] in ascending first_step, the first at 0: the train
        step is compiled once per phase and changes at each first_step. By default one phase,
        or two with the automask warm-up (--automask_warmup_epochs). Called after
        `make_optimizer`, which may rebind `self.model`."""
        if self.warmup_objective is None:
            return [(0, self.model, self.objective)]
        end = self.cfg.loss.automask_warmup_epochs * steps_per_epoch
        return [(0, self.model, self.warmup_objective), (end, self.model, self.objective)]

    def _predict_fn(self, variables, image):
        cfg = self.cfg
        sig = self.model.apply(variables, image, train=False, method="predict_depth")[0]
        disp, depth = geometry.disp_to_depth(sig, cfg.model.min_depth, cfg.model.max_depth)
        return {"disp": disp, "depth": depth}

    def _visualize_fn(self, variables, batch):
        cfg = self.cfg
        outputs = self.model.apply(variables, batch, train=False)
        sig = outputs.disps[0]
        _, depth = geometry.disp_to_depth(sig, cfg.model.min_depth, cfg.model.max_depth)
        T = md2.POSE_SOURCES[cfg.model.pose_source](outputs, batch, cfg.data.frame_ids)
        reproj = md2.reprojection_errors(batch.images, depth, batch.K, T, cfg.loss.ssim_alpha,
                                         geometry.SAMPLING[cfg.loss.sampling])
        ident = md2.identity_errors(batch.images, cfg.loss.ssim_alpha)
        _, mask = photometric.min_reprojection(reproj, ident if cfg.loss.automask else None)
        return {"disparity": sig[..., 0], "automask": mask[..., 0]}

    # -- shared behaviour
    @staticmethod
    def variables(state):
        return {"params": state["params"], "batch_stats": state["batch_stats"]}

    def predict(self, variables, images) -> dict:
        """images (B, H, W, 3) -> dict of numpy (B, H, W, 1) maps: scaled 'disp', 'depth'
        (and 'uncertainty' for uncertainty methods)."""
        return {k: np.asarray(v) for k, v in self._predict(variables, jnp.asarray(images)).items()}

    def load_pretrained(self, state, cfg: Config):
        """Replaces both encoders' parameters with ImageNet weights from --weights_init."""
        if not cfg.model.weights_init:
            return state
        from jaxdepth.models.pretrained import apply_imagenet_weights

        return apply_imagenet_weights(state, cfg.model.weights_init,
                                              num_layers=cfg.model.num_layers,
                                              pose_num_layers=cfg.model.pose_num_layers)

    def visualize(self, state, batch) -> dict:
        """Pictures of the first sample: the input and colour-mapped / [0, 1] maps."""
        one = jax.tree.map(lambda x: jnp.asarray(x[:1]), batch)
        maps = self._visualize(self.variables(state), one)
        out = {"input": np.asarray(batch.images[0, 0])}
        for k, v in maps.items():
            v = np.asarray(v[0])
            out[k] = v.astype(np.float32) if k.endswith("mask") else colormap(v)
        return out

    def loader_options(self) -> dict:
        """Extra `KITTIRawDataset` arguments the evaluation loaders need for `predict_batch`
        (planes: the superpixel settings)."""
        return {}

    def predict_batch(self, variables, batch) -> dict:
        """`predict` on a loader batch (frame 0), with whatever else of the batch the method
        uses (planes: its K and superpixels)."""
        return self.predict(variables, batch.images[:, 0])

    def _validation_depth(self, variables, batch):
        """(B, H, W, 1) depth the validation pass scores for `batch`."""
        return self.predict_batch(variables, batch)["depth"]

    def validate(self, state, loader, cfg: Config) -> dict:
        """Median-scaled depth metrics on the validation split (its depth_gt at training
        resolution, capped at 80 m, no crop: an indicative number, not the Eigen protocol).
        With a metric-scale term (--velocity_weight / --gps_weight) also 'metric_abs_rel'
        (no scaling) and 'scale_ratio' (median over images of median(gt) / median(pred)), and
        'select' (what the best checkpoint minimises) is metric_abs_rel: the median-scaled
        error would pick a checkpoint from before the scale was learned."""
        variables = self.variables(state)
        gts, preds = [], []
        for i, batch in enumerate(loader.epoch(0)):
            if cfg.run.val_batches and i >= cfg.run.val_batches:
                break
            if batch.depth_gt is None:
                return {}
            depth = self._validation_depth(variables, batch)
            gts.extend(np.asarray(batch.depth_gt))
            preds.extend(depth[..., 0])
        if not gts:
            return {}
        res = metrics.evaluate_depth(gts, preds, crop=None, min_depth=1e-3, max_depth=80.0,
                                     scaling="median")
        out = {k: float(res[k]) for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1")}
        out["select"] = out["abs_rel"]
        if cfg.scale.velocity_weight > 0 or cfg.scale.gps_weight > 0:
            metric = metrics.evaluate_depth(gts, preds, crop=None, min_depth=1e-3,
                                            max_depth=80.0, scaling="none")
            out.update(metric_abs_rel=float(metric["abs_rel"]),
                       scale_ratio=float(metric["scale_ratio_median"]),
                       select=float(metric["abs_rel"]))
        return out


def init_depth_bias(cfg: Config):
    """The disparity head's initial bias for --init_depth (None: the default initialisation)."""
    m = cfg.model
    return geometry.depth_to_logit(m.init_depth, m.min_depth, m.max_depth) if m.init_depth \
        else None


def available():
    return sorted(set(_REGISTRY) | set(_MODULES))


def get(cfg: Config) -> Method:
    """The method named by --method."""
    name = cfg.loss.method
    if name not in _REGISTRY and name in _MODULES:
        importlib.import_module(_MODULES[name])
    if name not in _REGISTRY:
        raise ConfigError(f"--method={name}: unknown (available: {', '.join(available())})")
    return _REGISTRY[name](cfg)
