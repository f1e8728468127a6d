"""Training methods chosen once at set-up: a network, its objective, and how to predict,
validate and visualise with it. Variants are separate entries here, never branches inside a
loss (``--method monodepth2``; later issues register their own)."""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxdepth import geometry, metrics, photometric
from jaxdepth.models.monodepth2_net import Monodepth2Net
from jaxdepth.objectives import monodepth2 as md2
from jaxdepth.training.config import Config, ConfigError
from jaxdepth.training.logging import colormap


@dataclasses.dataclass
class Method:
    name: str
    model: object
    objective: Callable
    cfg: Config
    _predict: Callable = None
    _visualize: Callable = None

    def __post_init__(self):
        cfg = self.cfg

        def predict_disp(variables, image):
            sig = self.model.apply(variables, image, train=False, method="predict_depth")[0]
            disp, depth = geometry.disp_to_depth(sig, cfg.model.min_depth, cfg.model.max_depth)
            return disp, depth

        def visualize(variables, batch):
            outputs = self.model.apply(variables, batch.images_aug, train=False)
            sig = outputs.disps[0]
            _, depth = geometry.disp_to_depth(sig, cfg.model.min_depth, cfg.model.max_depth)
            T = md2.source_poses(outputs.axisangle, outputs.translation, cfg.data.frame_ids)
            reproj = md2.reprojection_errors(batch.images, depth, batch.K, T, cfg.loss.ssim_alpha)
            ident = md2.identity_errors(batch.images, cfg.loss.ssim_alpha)
            _, mask = photometric.min_reprojection(reproj, ident if cfg.loss.automask else None)
            return sig[..., 0], mask[..., 0]

        self._predict = jax.jit(predict_disp)
        self._visualize = jax.jit(visualize)

    @staticmethod
    def variables(state):
        return {"params": state["params"], "batch_stats": state["batch_stats"]}

    def predict(self, variables, images):
        """images (B, H, W, 3) -> (scaled disparity, depth), each (B, H, W, 1) numpy."""
        disp, depth = self._predict(variables, jnp.asarray(images))
        return np.asarray(disp), np.asarray(depth)

    def load_pretrained(self, state, cfg: Config):
        """Replaces both encoders' parameters with ImageNet weights from --weights_init."""
        if not cfg.model.weights_init:
            return state
        from jaxdepth.models import convert

        return convert.apply_imagenet_weights(state, cfg.model.weights_init,
                                              num_layers=cfg.model.num_layers,
                                              pose_num_layers=cfg.model.pose_num_layers)

    def visualize(self, state, batch) -> dict:
        """Pictures of the first sample: input, colour-mapped disparity, automask."""
        one = jax.tree.map(lambda x: x[:1], batch)
        sig, mask = self._visualize(self.variables(state), jax.tree.map(jnp.asarray, one))
        return {"input": np.asarray(batch.images[0, 0]),
                "disparity": colormap(np.asarray(sig[0])),
                "automask": np.asarray(mask[0], np.float32)}

    def validate(self, state, loader, cfg: Config) -> dict:
        """Median-scaled depth metrics on the validation split (its depth_gt at training
        resolution; capped at 80 m, no crop — an indicative number, not the Eigen protocol)."""
        variables = self.variables(state)
        gts, preds = [], []
        for i, batch in enumerate(loader.epoch(0)):
            if cfg.run.val_batches and i >= cfg.run.val_batches:
                break
            if batch.depth_gt is None:
                return {}
            _, depth = self.predict(variables, batch.images[:, 0])
            gts.extend(np.asarray(batch.depth_gt))
            preds.extend(depth[..., 0])
        if not gts:
            return {}
        res = metrics.evaluate_depth(gts, preds, crop=None, min_depth=1e-3, max_depth=80.0,
                                     scaling="median")
        return {k: float(res[k]) for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1")}


def get(cfg: Config) -> Method:
    """The method named by --method."""
    name = cfg.loss.method
    if name == "monodepth2":
        model = Monodepth2Net(frame_ids=tuple(cfg.data.frame_ids), num_layers=cfg.model.num_layers,
                              pose_num_layers=cfg.model.pose_num_layers,
                              scales=tuple(cfg.model.scales))
        return Method(name, model, md2.make_objective(cfg), cfg)
    raise ConfigError(f"--method={name}: unknown (available: monodepth2)")
