"""The `Config` sections of Monodepth2's extensions: VDN and the uncertainty baselines, plane
fitting, metric scale, ManyDepth's cost volume. Each field is a `setting` (default and
``--help`` text); each section's ``validate`` holds the checks of its fields.
"""
from __future__ import annotations

from dataclasses import dataclass

from jaxdepth.config.errors import ConfigError
from jaxdepth.config.fields import setting


# VDN's --point_estimate values (`truncnorm.DEPTH_POINT_ESTIMATES`), the paper's mode first.
POINT_ESTIMATES = ("mode", "median", "location")


@dataclass(frozen=True)
class VDNConfig:
    """Variational Depth Networks and the uncertainty baselines (--method vdn, ...)."""
    num_samples: int = setting(10, "VDN: posterior samples per training step (S)")
    num_test_samples: int = setting(
        100, "VDN: posterior samples for the depth variance at evaluation")
    prior: str = setting(
        "vamp", "VDN prior: vamp (VampPrior over --num_pseudo_inputs pseudo-images) | fixed "
        "(truncated normal, loc 0.5, scale 2.0)")
    num_pseudo_inputs: int = setting(20, "VDN: number of VampPrior pseudo-images (K)")
    prior_fixed_weight: float = setting(
        0.0, "VDN VampPrior: weight w of the fixed prior mixed in, p = (1 - w) VampPrior + w "
        "TN(0.5, 2.0) (0 = the paper's VampPrior); bounds the KL and its gradient where a "
        "posterior is far from every pseudo-image component")
    prior_fixed_anneal_epochs: int = setting(
        0, "VDN VampPrior: anneals the fixed prior's weight w linearly from 1 (the fixed prior "
        "alone) to w_end = --prior_fixed_weight over the first N epochs (update k uses w = 1 - "
        "(1 - w_end) min(1, (k + 1) / (N * steps_per_epoch))), so that the VampPrior takes "
        "over gradually; 0 = a constant w. Not in the paper")
    kl_weight: float = setting(
        1e-2, "VDN: weight of the KL term; KL and photometric term are both means over "
        "pixels, so 1 is the exact ELBO of the likelihood exp(-sum of errors)")
    kl_warmup_epochs: int = setting(
        0, "VDN: ramps the KL weight linearly from 0 to --kl_weight over the first N epochs "
        "(update k of the N * steps_per_epoch at (k + 1) / (N * steps_per_epoch) of it); 0 = "
        "the paper's constant weight. Not in the paper")
    sample_batch: int = setting(
        1, "VDN: posterior samples per rematerialised lax.map chunk (0 = one vmap "
        "over all samples: about 2x the memory, and slower on CPU: 2.83 against 2.59 s a "
        "step at 64x192, batch 8, S=10)")
    scale_init: float = setting(
        0.02, "VDN: posterior scale (scaled-disparity units) the scale head starts from")
    scale_gain: float = setting(
        0.05, "VDN: scale = clip(scale_init + scale_gain * linear head output, 1e-6, 3); "
        "the head's initial output is about +-0.3, so the initial scale spreads by "
        "+-0.3 scale_gain")
    point_estimate: str = setting(
        "mode", "VDN: the depth evaluation reports: mode (the posterior's mode in depth, VDN "
        "Eq. 8, the paper's), median (1 / the disparity median, also the depth median) or "
        "location (1 / the location, the disparity mode); as the scale grows the mode moves "
        "toward the camera, the median less (the truncation), the location not",
        choices=POINT_ESTIMATES)
    num_bins: int = setting(128, "discrete: number of disparity bins")
    teacher_checkpoint: str = setting(
        "", "self_teaching: run directory of the trained Monodepth2 teacher")

    def validate(self, cfg) -> None:
        if self.num_samples < 1:
            raise ConfigError(f"--num_samples={self.num_samples}: must be >= 1")
        if self.num_test_samples < 2:
            raise ConfigError(f"--num_test_samples={self.num_test_samples}: must be >= 2 (a "
                              "sample variance)")
        if self.prior not in ("vamp", "fixed"):
            raise ConfigError(f"--prior={self.prior}: must be vamp or fixed")
        if self.prior == "vamp" and self.num_pseudo_inputs < 1:
            raise ConfigError(f"--num_pseudo_inputs={self.num_pseudo_inputs}: the VampPrior "
                              "needs >= 1")
        if not 0.0 <= self.prior_fixed_weight < 1.0:
            raise ConfigError(f"--prior_fixed_weight={self.prior_fixed_weight}: must be in "
                              "[0, 1)")
        if self.prior_fixed_weight and self.prior != "vamp":
            raise ConfigError(f"--prior_fixed_weight={self.prior_fixed_weight}: only for "
                              "--prior=vamp (the fixed prior is already the fixed prior)")
        if self.prior_fixed_anneal_epochs < 0:
            raise ConfigError(f"--prior_fixed_anneal_epochs={self.prior_fixed_anneal_epochs}: "
                              "must be >= 0")
        if self.prior_fixed_anneal_epochs and (self.prior != "vamp"
                                               or cfg.loss.method != "vdn"):
            raise ConfigError(f"--prior_fixed_anneal_epochs={self.prior_fixed_anneal_epochs}: "
                              "only for --method=vdn with --prior=vamp (it anneals the fixed "
                              "prior's share of the VampPrior mixture)")
        if self.point_estimate != "mode" and cfg.loss.method != "vdn":
            raise ConfigError(f"--point_estimate={self.point_estimate}: only for --method=vdn "
                              f"(--method={cfg.loss.method} has no disparity posterior)")
        if self.kl_weight < 0:
            raise ConfigError(f"--kl_weight={self.kl_weight}: must be >= 0")
        if self.kl_warmup_epochs < 0:
            raise ConfigError(f"--kl_warmup_epochs={self.kl_warmup_epochs}: must be >= 0")
        if self.kl_warmup_epochs and cfg.loss.method != "vdn":
            raise ConfigError(f"--kl_warmup_epochs={self.kl_warmup_epochs}: only for "
                              f"--method=vdn (--method={cfg.loss.method} has no KL term)")
        if self.sample_batch < 0:
            raise ConfigError(f"--sample_batch={self.sample_batch}: must be >= 0 (0 = all "
                              "samples)")
        if not 1e-6 <= self.scale_init <= 3.0:
            raise ConfigError(f"--scale_init={self.scale_init}: must be inside the scale clip "
                              "[1e-6, 3]")
        if self.scale_gain <= 0:
            raise ConfigError(f"--scale_gain={self.scale_gain}: must be positive")
        if self.num_bins < 2:
            raise ConfigError(f"--num_bins={self.num_bins}: must be >= 2")
        if cfg.loss.method == "self_teaching" and not self.teacher_checkpoint:
            raise ConfigError("--teacher_checkpoint=: --method=self_teaching needs a trained "
                              "Monodepth2 run directory")


@dataclass(frozen=True)
class PlanesConfig:
    """Plane fitting: superpixels, Normal-2-Depth, superpixel and normal losses (--method planes;
    defaults: the paper's 4ch + N2D + continuous + normal loss)."""
    input_channels: int = setting(
        4, "planes: depth-encoder input, 3 (RGB) | 4 (RGB + superpixel boundary map) "
        "| 6 (RGB + per-superpixel mean colour)")
    superpixel_method: str = setting(
        "felzenszwalb", "planes: felzenszwalb | slic (cached by bin/precompute_superpixels.py, "
        "else computed while loading)")
    felzenszwalb_scale: float = setting(
        120.0, "planes: Felzenszwalb scale (larger = larger superpixels)")
    felzenszwalb_sigma: float = setting(0.8, "planes: Felzenszwalb Gaussian pre-smoothing")
    felzenszwalb_min_size: int = setting(
        80, "planes: Felzenszwalb minimum superpixel size (pixels)")
    slic_segments: int = setting(100, "planes: SLIC number of segments")
    slic_compactness: float = setting(0.9, "planes: SLIC compactness")
    slic_sigma: float = setting(
        0.8, "planes: SLIC Gaussian pre-smoothing (the paper prints 80, likely a typo "
        "for 0.8)")
    n2d: bool = setting(
        True, "planes: Normal-to-Depth, a 3-channel plane head whose inverse depth n^T K^-1 p "
        "replaces the disparity head")
    smoothness: str = setting(
        "continuous", "planes: smoothness term, monodepth2 (edge-aware) | binary (Eq. 7) | "
        "continuous (Eq. 8)")
    binary_join_threshold: float = setting(
        0.0, "planes: binary mask keeps smoothing across superpixel edges whose "
        "image gradient is below this (0 = Eq. 7)")
    normal_loss_weight: float = setting(   # needs --n2d
        0.01, "planes: weight alpha of the normal loss (Eq. 10); 0 disables it")
    normal_loss_kind: str = setting(
        "l1", "planes: l1 (Eq. 10) | std (per-superpixel standard deviation)")

    def validate(self, cfg) -> None:
        if self.input_channels not in (3, 4, 6):
            raise ConfigError(f"--input_channels={self.input_channels}: must be 3, 4 or 6")
        if self.superpixel_method not in ("felzenszwalb", "slic"):
            raise ConfigError(f"--superpixel_method={self.superpixel_method}: felzenszwalb or "
                              "slic")
        if self.smoothness not in ("monodepth2", "binary", "continuous"):
            raise ConfigError(f"--smoothness={self.smoothness}: monodepth2, binary or "
                              "continuous")
        if self.normal_loss_kind not in ("l1", "std"):
            raise ConfigError(f"--normal_loss_kind={self.normal_loss_kind}: l1 or std")
        if self.normal_loss_weight < 0:
            raise ConfigError(f"--normal_loss_weight={self.normal_loss_weight}: must be >= 0")
        if self.normal_loss_weight > 0 and not self.n2d and cfg.loss.method == "planes":
            raise ConfigError(f"--normal_loss_weight={self.normal_loss_weight}: the normal loss "
                              "acts on plane coefficients and needs --n2d")
        for name in ("felzenszwalb_scale", "slic_compactness", "felzenszwalb_min_size",
                     "slic_segments"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"--{name}={getattr(self, name)}: must be positive")
        for name in ("felzenszwalb_sigma", "slic_sigma", "binary_join_threshold"):
            if getattr(self, name) < 0:
                raise ConfigError(f"--{name}={getattr(self, name)}: must be >= 0")


@dataclass(frozen=True)
class ScaleConfig:
    """Metric scale: velocity / GPS-to-scale supervision of the pose translations (any
    method)."""
    velocity_weight: float = setting(
        0.0, "weight of PackNet's velocity term | ||t|| - |v| dt | (0 = off; 0.1 in "
        "PackNet); needs oxts speed and timestamps")
    velocity_warmup_epochs: int = setting(
        0, "the velocity term has --velocity_warmup_weight in the first "
        "this many epochs, --velocity_weight after (0 = constant)")
    velocity_warmup_weight: float = setting(
        0.0, "the velocity term's weight during --velocity_warmup_epochs")
    gps_weight: float = setting(
        0.0, "weight of the G2S GPS-to-scale term (||G|| / ||t|| - 1)^2 (0 = off); needs "
        "oxts GPS")
    gps_weight_schedule: str = setting(
        "constant", "G2S weight: constant | g2s_epoch (times exp(epoch - num_epochs + 1), "
        "the reference's schedule)")
    gps_drop_altitude: bool = setting(
        False, "G2S on the horizontal distance only (camera x, z vs east, north)")

    def validate(self, cfg) -> None:
        for name in ("velocity_weight", "gps_weight", "velocity_warmup_weight",
                     "velocity_warmup_epochs"):
            if getattr(self, name) < 0:
                raise ConfigError(f"--{name}={getattr(self, name)}: must be >= 0")
        if self.velocity_warmup_epochs > 0 and self.velocity_weight <= 0:
            raise ConfigError(f"--velocity_warmup_epochs={self.velocity_warmup_epochs}: needs "
                              "--velocity_weight > 0 (the weight after the warm-up)")
        if self.gps_weight_schedule not in ("constant", "g2s_epoch"):
            raise ConfigError(f"--gps_weight_schedule={self.gps_weight_schedule}: constant or "
                              "g2s_epoch")
        if self.gps_weight > 0 and cfg.data.dataset == "kitti_odom":
            raise ConfigError(f"--gps_weight={self.gps_weight}: KITTI odometry has no GPS (use "
                              "--velocity_weight, whose speed comes from the odometry poses)")


@dataclass(frozen=True)
class MultiFrameConfig:
    """ManyDepth's adaptive cost volume (--method manydepth; defaults: its reference options)."""
    num_depth_bins: int = setting(96, "manydepth: depth hypotheses of the cost volume")
    hypotheses_per_step: int = setting(
        1, "manydepth: hypotheses the cost volume warps at once (a scan over "
        "chunks of this size; 1 is fastest on CPU; 0: all in one vmap, "
        "for accelerators)")
    matching_border: int = setting(
        2, "manydepth: cost-volume samples this close to the lookup map's edge "
        "are invalid (pixels)")
    depth_bin_momentum: float = setting(
        0.99, "manydepth: moving-average weight of the old adaptive depth range")
    depth_range_percentile: float = setting(
        0.0, "manydepth: per-image teacher-depth percentiles p and 100 - p that set the "
        "adaptive range's ends (before its 10 % widening); 0 = the image's minimum and "
        "maximum (the reference)")
    min_depth_bin_init: float = setting(
        0.1, "manydepth: initial lower end of the adaptive depth range (m)")
    max_depth_bin_init: float = setting(
        10.0, "manydepth: initial upper end of the adaptive depth range (m)")
    static_camera_prob: float = setting(
        0.25, "manydepth: per-sample probability of the static-camera augmentation")
    missing_frame_prob: float = setting(
        0.25, "manydepth: per-sample probability of the missing-frame augmentation")
    freeze_teacher_epoch: int = setting(
        15, "manydepth: epoch from which the teacher, the pose network and the "
        "adaptive depth range are frozen")
    consistency_weight: float = setting(
        1.0, "manydepth: weight of the L1 consistency loss to the teacher")
    multi_pose_gradient: bool = setting(
        False, "manydepth: the multi-frame reprojection loss also trains the pose "
        "network; false (the reference): poses are constants in that loss")

    def validate(self, cfg) -> None:
        if self.num_depth_bins < 2:
            raise ConfigError(f"--num_depth_bins={self.num_depth_bins}: must be >= 2")
        if self.hypotheses_per_step < 0:
            raise ConfigError(f"--hypotheses_per_step={self.hypotheses_per_step}: must be >= 0 "
                              "(0: all hypotheses in one vmap)")
        if self.matching_border < 0:
            raise ConfigError(f"--matching_border={self.matching_border}: must be >= 0")
        if not 0.0 <= self.depth_bin_momentum < 1.0:
            raise ConfigError(f"--depth_bin_momentum={self.depth_bin_momentum}: must be in "
                              "[0, 1)")
        if not 0.0 <= self.depth_range_percentile < 50.0:
            raise ConfigError(f"--depth_range_percentile={self.depth_range_percentile}: must "
                              "be in [0, 50)")
        if not 0.0 < self.min_depth_bin_init < self.max_depth_bin_init:
            raise ConfigError(f"--min_depth_bin_init={self.min_depth_bin_init} "
                              f"--max_depth_bin_init={self.max_depth_bin_init}: need 0 < min < "
                              "max")
        for name in ("static_camera_prob", "missing_frame_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"--{name}={getattr(self, name)}: must be in [0, 1]")
        if self.static_camera_prob + self.missing_frame_prob > 1.0:
            raise ConfigError(f"--static_camera_prob={self.static_camera_prob} + "
                              f"--missing_frame_prob={self.missing_frame_prob}: the two "
                              "augmentations exclude each other, their probabilities must sum "
                              "to <= 1")
        if self.freeze_teacher_epoch < 0:
            raise ConfigError(f"--freeze_teacher_epoch={self.freeze_teacher_epoch}: must be "
                              ">= 0")
        if self.consistency_weight < 0:
            raise ConfigError(f"--consistency_weight={self.consistency_weight}: must be >= 0")
