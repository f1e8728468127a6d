"""Run logs: tensorboardX scalars and pictures (inputs, colour-mapped disparity, automask;
the colour map is `jaxdepth.methods.pictures.colormap`) and the run header. numpy only on
this side of the step."""
from __future__ import annotations

import os

import numpy as np
from tensorboardX import SummaryWriter


def run_header(cfg, *, split_path: str, samples: int, steps_per_epoch: int, total_steps: int,
               start_step: int, devices: list, process_count: int,
               phases: list[tuple[int, str]], compile_cache: str = "") -> str:
    """The block `train` prints before its first step: what it trains on, on what, how, and
    that the first step waits for compilation. `devices`: the global jax devices;
    `phases`: (first step, label) of each compiled train step; `compile_cache`: the
    persistent compilation cache folder ("" = none)."""
    d, m, o = cfg.data, cfg.model, cfg.optim
    per_proc = o.batch_size // max(process_count, 1)
    kinds = sorted({dev.device_kind for dev in devices})
    lines = [
        f"jaxdepth train: --method={cfg.loss.method} (ResNet-{m.num_layers} depth, "
        f"{d.height}x{d.width}, scales {','.join(map(str, m.scales))}, frames "
        f"{','.join(map(str, d.frame_ids))}, depth {m.min_depth:g}..{m.max_depth:g} m)",
        f"  data:    --dataset={d.dataset} {d.data_path}, split {split_path}: {samples} samples, "
        f"{steps_per_epoch} steps per epoch at --batch_size={o.batch_size}"
        + (f" ({per_proc} per process)" if process_count > 1 else ""),
        f"  steps:   {start_step} -> {total_steps} (--num_epochs={o.num_epochs}"
        + (f", --max_steps={o.max_steps}" if o.max_steps > 0 else "") + ")",
        f"  devices: {len(devices)} x {'/'.join(kinds)}"
        + ("" if kinds == [devices[0].platform] else f" ({devices[0].platform})")
        + f", {process_count} process{'es' if process_count > 1 else ''}",
    ]
    if len(phases) > 1:
        lines.append("  phases:  " + "; ".join(f"from step {first + 1}: {label}"
                                                for first, label in phases)
                     + " (each compiles its own train step"
                     + (", the later ones in the background while the first trains)"
                        if process_count == 1 else ")"))
    if process_count > 1 and cfg.run.val_every:
        lines.append("  validation: off with several processes (--val_every is ignored, no best/ "
                     "checkpoint); evaluate the checkpoints with bin/evaluate.py")
    lines.append(f"  run_dir: {cfg.run.run_dir} (tensorboard: {cfg.run.run_dir}/tb)")
    lines.append("compiling the train step: the first step waits for XLA (minutes on CPU"
                 + (f"; seconds when {compile_cache} holds it from an earlier run"
                    if compile_cache else "") + ") ...")
    return "\n".join(lines)


class RunLogger:
    """tensorboardX writer for one run (only process 0 writes)."""

    def __init__(self, run_dir: str, enabled: bool = True):
        self.writer = None
        if enabled:
            self.writer = SummaryWriter(os.path.join(run_dir, "tb"))

    def scalars(self, step: int, values: dict, prefix: str = "train"):
        if self.writer is None:
            return
        for k, v in values.items():
            self.writer.add_scalar(f"{prefix}/{k}", float(v), step)

    def images(self, step: int, images: dict):
        """images: name -> (H, W, 3) uint8 or (H, W) float in [0, 1]."""
        if self.writer is None:
            return
        for k, img in images.items():
            img = np.asarray(img)
            if img.ndim == 2:
                img = np.repeat(img[..., None], 3, axis=-1)
            if img.dtype != np.uint8:
                img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
            self.writer.add_image(k, img, step, dataformats="HWC")

    def text(self, step: int, name: str, value: str):
        if self.writer is not None:
            self.writer.add_text(name, value, step)

    def close(self):
        if self.writer is not None:
            self.writer.close()
