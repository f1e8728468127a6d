"""Checkpoints with orbax: the latest N in ``<run>/checkpoints``, the best by validation in
``<run>/best``, each with a JSON record (step, epoch, metrics, config) beside the state.

Orbax writes each step to a temporary directory and renames it when complete, so a run killed
mid-save (SIGKILL included) resumes from the last complete checkpoint. Everything here is
behind four functions so that a move to orbax's v1 API stays local.
"""
from __future__ import annotations

import os
import shutil
from typing import Optional

import orbax.checkpoint as ocp


class Checkpointer:
    """Latest-N checkpoint manager (+ a best-by-metric one) for a run directory."""

    def __init__(self, run_dir: str, keep: int = 3, async_save: bool = True):
        self.run_dir = os.path.abspath(run_dir)
        opts = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True,
                                            enable_async_checkpointing=async_save)
        self._latest = ocp.CheckpointManager(os.path.join(self.run_dir, "checkpoints"),
                                             options=opts)
        best_opts = ocp.CheckpointManagerOptions(max_to_keep=1, create=True,
                                                 enable_async_checkpointing=False)
        self._best = ocp.CheckpointManager(os.path.join(self.run_dir, "best"), options=best_opts)
        self._best_value = self._read_best_value()

    def _read_best_value(self) -> Optional[float]:
        step = self._best.latest_step()
        if step is None:
            return None
        return self._restore_meta(self._best, step).get("best_value")

    def save(self, step: int, state, meta: dict):
        """Saves the state (async) and its JSON record at `step`."""
        self._latest.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)), force=True)

    def save_if_best(self, step: int, state, meta: dict, value: float) -> bool:
        """Keeps `state` as the best checkpoint when `value` (lower is better) improves."""
        if self._best_value is not None and not value < self._best_value:
            return False
        self._best_value = float(value)
        meta = dict(meta, best_value=float(value))
        self._best.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)), force=True)
        self._best.wait_until_finished()
        return True

    def latest_step(self) -> Optional[int]:
        self._latest.wait_until_finished()
        return self._latest.latest_step()

    def restore(self, abstract_state, step: Optional[int] = None, best: bool = False):
        """-> (state, meta) from the given step (default latest) or the best checkpoint."""
        mngr = self._best if best else self._latest
        mngr.wait_until_finished()
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {mngr.directory}")
        out = mngr.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract_state), meta=ocp.args.JsonRestore()))
        return out["state"], dict(out["meta"])

    @staticmethod
    def _restore_meta(mngr, step):
        out = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        return dict(out["meta"])

    def wait(self):
        self._latest.wait_until_finished()
        self._best.wait_until_finished()

    def close(self):
        self._latest.close()
        self._best.close()


def saved_steps(run_dir: str) -> list[int]:
    """The completed checkpoint steps in ``<run_dir>/checkpoints`` and ``<run_dir>/best``
    (sorted, without opening orbax: step folders are named by their step; a save in progress
    is a temporary folder with a suffix)."""
    steps = set()
    for sub in ("checkpoints", "best"):
        d = os.path.join(run_dir, sub)
        if os.path.isdir(d):
            steps.update(int(n) for n in os.listdir(d)
                         if n.isdigit() and os.path.isdir(os.path.join(d, n)))
    return sorted(steps)


def clear_run(run_dir: str):
    """Deletes ``<run_dir>/checkpoints``, ``best`` and ``tb`` (--overwrite: the old run's
    steps would outrank the new ones in the keep-N pruning, and its curves would mix with
    theirs)."""
    for sub in ("checkpoints", "best", "tb"):
        shutil.rmtree(os.path.join(run_dir, sub), ignore_errors=True)


def find_checkpoint(path: str):
    """Resolves a user-given --checkpoint: a run directory, its ``best`` / ``checkpoints``
    folder, or one step folder. Returns (manager_dir, step or None)."""
    path = os.path.abspath(path)
    if os.path.isdir(os.path.join(path, "best")) and os.listdir(os.path.join(path, "best")):
        return os.path.join(path, "best"), None
    if os.path.isdir(os.path.join(path, "checkpoints")):
        return os.path.join(path, "checkpoints"), None
    base = os.path.basename(path.rstrip("/"))
    if base.isdigit():
        return os.path.dirname(path), int(base)
    if os.path.isdir(path):
        return path, None
    raise FileNotFoundError(f"--checkpoint={path}: not a jaxdepth run or checkpoint directory")


def load_for_inference(path: str, abstract_state):
    """Restores a state from a run directory / checkpoint folder; also returns the record."""
    directory, step = find_checkpoint(path)
    mngr = ocp.CheckpointManager(directory)
    step = mngr.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"--checkpoint={path}: no checkpoint steps in {directory}")
    out = mngr.restore(step, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(abstract_state), meta=ocp.args.JsonRestore()))
    mngr.close()
    return out["state"], dict(out["meta"])


def read_record(path: str) -> dict:
    """The JSON record (config, step, metrics) of a checkpoint, without restoring arrays."""
    directory, step = find_checkpoint(path)
    mngr = ocp.CheckpointManager(directory)
    step = mngr.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"--checkpoint={path}: no checkpoint steps in {directory}")
    meta = Checkpointer._restore_meta(mngr, step)
    mngr.close()
    return meta

