"""What every training method shares: the `Method` machinery (objective with the metric-scale
terms, automask warm-up phases, optimiser, prediction, pictures, validation), the optimiser
itself, and the registry behind ``--method``.

Variants are separate `Method` subclasses, each registered under its ``--method`` name and
chosen once at set-up, never branches inside one loss. Adding a method touches three places:
a module in jaxdepth/methods/ with a ``@register("name")`` subclass, its import line in
jaxdepth/methods/__init__.py (importing the package fills the registry), and the name in
`jaxdepth.config.METHODS` (the flag's values, kept jax-free there).
"""
from __future__ import annotations

from typing import Dict

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxdepth import metrics
from jaxdepth.config import Config, ConfigError, lr_boundaries, replace
from jaxdepth.methods.pictures import colormap
from jaxdepth.objectives import scale as scale_terms

_REGISTRY: Dict[str, type] = {}


def register(name: str):
    """Class decorator: the `Method` subclass trained by ``--method=name``."""
    def deco(cls):
        _REGISTRY[name] = cls
        cls.name = name
        return cls

    return deco


def make_optimizer(cfg: Config, steps_per_epoch: int):
    """(optax optimiser, learning-rate schedule): Adam with Monodepth2's step decay (see
    `config.lr_boundaries`), after a linear warm-up of `--lr_warmup_epochs` if set."""
    decayed = optax.piecewise_constant_schedule(
        cfg.optim.learning_rate, lr_boundaries(cfg.optim, steps_per_epoch))
    warmup_steps = cfg.optim.lr_warmup_epochs * steps_per_epoch
    if warmup_steps <= 0:
        return optax.adam(decayed), decayed

    def schedule(count):
        ramp = jnp.minimum(1.0, (count + 1) / warmup_steps)
        return decayed(count) * ramp

    return optax.adam(schedule), schedule


class Method:
    """A training method: its network (`build_model`), its objective (`build_objective`),
    how it predicts (`_predict_fn`: eval-mode outputs as a dict with at least 'disp' and
    'depth', optionally 'uncertainty') and what it pictures (`_visualize_fn`).

    Subclasses implement those four and override the rest where they differ (optimiser,
    phases, pretrained weights, loader options, validation depth). To add a method, write a
    module in jaxdepth/methods/ with a ``@register("name")`` subclass (of
    `jaxdepth.methods.monodepth2.Monodepth2Method` when it keeps Monodepth2's network
    layout and pictures), add its import to jaxdepth/methods/__init__.py and its name to
    `jaxdepth.config.METHODS`.
    """

    name = ""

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

    # -- what subclasses implement
    def build_model(self, cfg: Config):
        """The Flax network: ``apply(variables, batch, train=...)`` gives the outputs the
        objective reads."""
        raise NotImplementedError

    def build_objective(self, cfg: Config):
        """objective(outputs, batch, key) -> (loss, aux scalars), bound to `cfg` once."""
        raise NotImplementedError

    def _predict_fn(self, variables, image):
        raise NotImplementedError

    def _visualize_fn(self, variables, batch):
        raise NotImplementedError

    # -- shared behaviour, overridden where a method differs
    def make_optimizer(self, cfg: Config, steps_per_epoch: int):
        """(optax optimiser, learning-rate schedule); by default the module's `make_optimizer`."""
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

    def phase_labels(self, starts: list[int], steps_per_epoch: int) -> list[str]:
        """What changes at each train phase's first step (`starts`, as `train_phases`
        gives them), for the run header and the log; "training" where nothing is said."""
        return [", ".join(n for n in self._phase_notes(first, steps_per_epoch) if n)
                or "training" for first in starts]

    def _phase_notes(self, first: int, steps_per_epoch: int) -> list[str]:
        """The notes on the phase that begins at step `first` ("" for a switch that lies
        behind it)."""
        if self.warmup_objective is None:
            return []
        warm = self.cfg.loss.automask_warmup_epochs * steps_per_epoch
        return ["automask warm-up, no automask" if first < warm else
                "automask on" if first == warm else ""]

    def teacher_checkpoint(self, cfg: Config) -> str:
        """The trained run this method learns from ("" for none): the training loop restores
        it and passes its (config, variables) to `load_pretrained` as `teacher`."""
        return ""

    def load_pretrained(self, state, cfg: Config, teacher=None):
        """The initial train state with pretrained weights put in (--weights_init; `teacher`:
        the restored `teacher_checkpoint`). By default nothing to put in."""
        return state

    @staticmethod
    def variables(state):
        return {"params": state["params"], "batch_stats": state["batch_stats"]}

    def predict(self, variables, images) -> dict:
        """images (B, H, W, 3) -> dict of numpy (B, H, W, 1) maps: scaled 'disp', 'depth'
        (and 'uncertainty' for uncertainty methods)."""
        return {k: np.asarray(v) for k, v in self._predict(variables, jnp.asarray(images)).items()}

    def visualize(self, state, batch) -> dict:
        """Pictures of the first sample: the input and colour-mapped / [0, 1] maps."""
        one = jax.tree.map(lambda x: jnp.asarray(x[:1]), batch)
        maps = self._visualize(self.variables(state), one)
        out = {"input": np.asarray(batch.images[0, 0])}
        for k, v in maps.items():
            v = np.asarray(v[0])
            out[k] = v.astype(np.float32) if k.endswith("mask") else colormap(v)
        return out

    def collapse_hint(self) -> str:
        """A sentence the training loop's collapse warning adds for this method ("" for
        none)."""
        return ""

    def loader_options(self) -> dict:
        """Extra `KITTIRawDataset` arguments the training and evaluation loaders need for
        what the method reads from a batch beyond the images (planes: the superpixel
        settings)."""
        return {}

    def predict_batch(self, variables, batch) -> dict:
        """`predict` on a loader batch (frame 0), with whatever else of the batch the method
        uses (planes: its K and superpixels)."""
        return self.predict(variables, batch.images[:, 0])

    def _validation_depth(self, variables, batch):
        """(B, H, W, 1) depth the validation pass scores for `batch`."""
        return self.predict_batch(variables, batch)["depth"]

    def _validation_depths(self, variables, batch) -> dict:
        """{"": the depth validation scores and selects on, name: another estimate of the same
        network whose abs_rel is logged beside it as 'abs_rel_<name>' (VDN: its location)}."""
        return {"": self._validation_depth(variables, batch)}

    def validate(self, state, loader, cfg: Config) -> dict:
        """Median-scaled depth metrics on the validation split (its depth_gt at training
        resolution, capped at 80 m, no crop: an indicative number, not the Eigen protocol).
        Other estimates of `_validation_depths` add 'abs_rel_<name>' (median-scaled).
        When the run's depth is metric, with a metric-scale term (--velocity_weight /
        --gps_weight) or ground-truth poses (--pose_source=gt, the ScanNet protocol, whose
        depth is scored and fused unscaled), also 'metric_abs_rel' (no scaling) and
        'scale_ratio' (median over images of median(gt) / median(pred)), and 'select' (what
        the best checkpoint minimises) is metric_abs_rel: the median-scaled error would pick
        a checkpoint from before the scale was learned, or one with the wrong scale."""
        variables = self.variables(state)
        gts, estimates = [], {}
        for i, batch in enumerate(loader.epoch(0)):
            if cfg.run.val_batches and i >= cfg.run.val_batches:
                break
            if batch.depth_gt is None:
                return {}
            depths = self._validation_depths(variables, batch)
            gts.extend(np.asarray(batch.depth_gt))
            for name, depth in depths.items():
                estimates.setdefault(name, []).extend(np.asarray(depth)[..., 0])
        if not gts:
            return {}
        preds = estimates.pop("")
        res = metrics.evaluate_depth(gts, preds, crop=None, min_depth=1e-3, max_depth=80.0,
                                     scaling="median")
        out = {k: float(res[k]) for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1")}
        out["select"] = out["abs_rel"]
        for name, other in estimates.items():
            out[f"abs_rel_{name}"] = float(metrics.evaluate_depth(
                gts, other, crop=None, min_depth=1e-3, max_depth=80.0,
                scaling="median")["abs_rel"])
        if metric_depth(cfg):
            metric = metrics.evaluate_depth(gts, preds, crop=None, min_depth=1e-3,
                                            max_depth=80.0, scaling="none")
            out.update(metric_abs_rel=float(metric["abs_rel"]),
                       scale_ratio=float(metric["scale_ratio_median"]),
                       select=float(metric["abs_rel"]))
        return out


def metric_depth(cfg: Config) -> bool:
    """Whether the run's depth has metric scale: a velocity or GPS term ties it to metres, or
    the warps use ground-truth poses (--pose_source=gt)."""
    return (cfg.scale.velocity_weight > 0 or cfg.scale.gps_weight > 0
            or cfg.model.pose_source == "gt")


def available():
    """The registered ``--method`` names, sorted."""
    return sorted(_REGISTRY)


def get(cfg: Config) -> Method:
    """The method named by --method."""
    name = cfg.loss.method
    if name not in _REGISTRY:
        raise ConfigError(f"--method={name}: unknown (available: {', '.join(available())})")
    return _REGISTRY[name](cfg)
