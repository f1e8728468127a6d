"""Checkpoints with orbax: the latest N in ``<run>/checkpoints``, the best by validation in
``<run>/best``, each with a JSON record (step, epoch, metrics, config) beside the state.

Orbax writes each step to a temporary directory and renames it when complete, so a run killed
mid-save (SIGKILL included) resumes from the last complete checkpoint. Every save also gets an
integrity record, ``<step>/integrity.json`` (size and sha256 of each file), and every restore
goes through `restore_step`, which checks the files against it and the values for NaN / Inf:
changed or truncated bytes are named (step, file) instead of restoring garbage, and `--resume`
falls back to the newest intact step. Everything here is behind a few functions so that a move
to orbax's v1 API stays local.
"""
from __future__ import annotations

import glob
import hashlib
import json
import logging
import os
import shutil
from typing import Optional

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

from jaxdepth.config import Config
from jaxdepth.data.errors import DataError
from jaxdepth.data.io import atomic_open
from jaxdepth.methods.monodepth2 import weights_folder_config
from jaxdepth.models import pretrained

log = logging.getLogger(__name__)

RECORD = "integrity.json"
# Orbax's step bookkeeping (item handler names, timestamps), rewritten when the step commits,
# after the record: not hashed; orbax restores without it (the items are named by the caller).
_UNHASHED = ("_CHECKPOINT_METADATA",)
_ORBAX_TMP = ".orbax-checkpoint-tmp"  # orbax's suffix for a step folder still being written


class CheckpointError(DataError):
    """A checkpoint that is not as it was saved (changed, truncated or missing files, an
    unreadable integrity record, NaN / Inf values) or that orbax cannot restore; the message
    names the step folder and the file or leaf."""


# ----------------------------------------------------------------------------- integrity

def _sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _data_files(step_dir: str) -> list[str]:
    """The files of a step folder, relative to it, without the record (and its temporary)."""
    out = []
    for root, _, names in os.walk(step_dir):
        for name in names:
            rel = os.path.relpath(os.path.join(root, name), step_dir)
            if rel not in (RECORD,) + _UNHASHED and not rel.startswith("." + RECORD):
                out.append(rel)
    return sorted(out)


def write_integrity_record(step_dir: str) -> None:
    """Writes ``<step_dir>/integrity.json``: bytes and sha256 of every file of a completed save.

    Through a temporary file and a rename, so a record is never half-written; called only once
    orbax has finished the step, so a record means a complete save."""
    files = {}
    for rel in _data_files(step_dir):
        path = os.path.join(step_dir, rel)
        files[rel] = {"bytes": os.path.getsize(path), "sha256": _sha256(path)}
    with atomic_open(os.path.join(step_dir, RECORD)) as f:
        json.dump({"format": 1, "files": files}, f, indent=1, sort_keys=True)


def verify_integrity(step_dir: str) -> Optional[dict]:
    """Checks every file of a step folder against its integrity record.

    Returns the record, or None when the folder has none (saved by a jaxdepth from before
    records); raises CheckpointError naming the step and the first file that differs."""
    where = f"checkpoint step {os.path.basename(step_dir)} is corrupt"
    path = os.path.join(step_dir, RECORD)
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as f:
            record = json.load(f)
        files = {rel: (int(v["bytes"]), str(v["sha256"])) for rel, v in record["files"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise CheckpointError(f"{where}: its integrity record is unreadable "
                              f"({type(err).__name__}: {err})", path) from None
    for rel, (size, sha) in sorted(files.items()):
        file = os.path.join(step_dir, rel)
        if not os.path.isfile(file):
            raise CheckpointError(f"{where}: the file is missing", file)
        if os.path.getsize(file) != size:
            raise CheckpointError(f"{where}: {os.path.getsize(file)} bytes where the save wrote "
                                  f"{size} (truncated or overwritten)", file)
        if _sha256(file) != sha:
            raise CheckpointError(f"{where}: its bytes changed since the save (sha256 differs "
                                  "from the integrity record)", file)
    return record


def _first_nonfinite_leaf(tree) -> Optional[str]:
    """The path of the first floating-point leaf holding NaN / Inf, or None. A saved state
    never does (the training loop stops before saving one), so such a leaf means bad bytes
    that still decoded (a checkpoint without a record, or one orbax misread)."""
    leaves = [(jax.tree_util.keystr(p), x) for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]
              if jnp.issubdtype(jnp.result_type(x), jnp.inexact)]
    finite = jax.device_get([jnp.all(jnp.isfinite(x)) for _, x in leaves])
    return next((name for (name, _), ok in zip(leaves, finite) if not ok), None)


def restore_step(mngr, step: int, abstract_state=None, with_state: bool = True) -> dict:
    """The one restore of jaxdepth -> ``{'meta': dict[, 'state': pytree]}`` of `step`.

    Checks the files against the integrity record (a record-less checkpoint of an older
    jaxdepth restores with a warning), restores through orbax, and checks the state for
    NaN / Inf. CheckpointError (naming step and file or leaf) on any failure, so training,
    evaluation and inference all refuse the same checkpoints."""
    step_dir = os.path.join(str(mngr.directory), str(step))
    if not os.path.isdir(step_dir):
        raise FileNotFoundError(f"{step_dir}: no such checkpoint step")
    if verify_integrity(step_dir) is None:
        log.warning("%s: no integrity record (saved by an older jaxdepth, or the run stopped "
                    "right after this save); restoring it unverified", step_dir)
    args = {"meta": ocp.args.JsonRestore()}
    if with_state:
        args["state"] = ocp.args.StandardRestore(abstract_state)
    try:
        out = dict(mngr.restore(step, args=ocp.args.Composite(**args)))
    except Exception as err:  # orbax / tensorstore report damaged files in many ways
        text = " ".join(str(err).split())[:300]
        raise CheckpointError(f"checkpoint step {step} cannot be restored "
                              f"({type(err).__name__}: {text})", step_dir) from None
    out["meta"] = dict(out["meta"])
    if with_state:
        bad = _first_nonfinite_leaf(out["state"])
        if bad is not None:
            raise CheckpointError(f"checkpoint step {step} is corrupt: {bad} holds NaN / Inf",
                                  step_dir)
    return out


def restore_newest_intact(mngr, abstract_state=None):
    """-> (state, meta, step, skipped) from the newest step that `restore_step` accepts;
    skipped: [(step, reason)] of the newer ones it refused. FileNotFoundError when the
    manager has no step, CheckpointError (listing the reasons) when none is intact."""
    skipped = []
    for step in sorted(mngr.all_steps(), reverse=True):
        try:
            out = restore_step(mngr, step, abstract_state)
        except CheckpointError as err:
            skipped.append((step, str(err)))
            continue
        return out["state"], out["meta"], step, skipped
    if not skipped:
        raise FileNotFoundError(f"no checkpoint in {mngr.directory}")
    raise CheckpointError("no intact checkpoint: " + "; ".join(r for _, r in skipped),
                          str(mngr.directory))


def set_aside(directory: str, step: int, reason: str) -> str:
    """Renames step folder ``<step>`` to ``<step>.<reason>`` (``-N`` if taken): out of sight of
    orbax and --resume (not a number), kept for inspection. Returns the new path."""
    src = os.path.join(directory, str(step))
    dst, n = f"{src}.{reason}", 1
    while os.path.exists(dst):
        dst, n = f"{src}.{reason}-{n}", n + 1
    os.rename(src, dst)
    return dst


def _is_primary() -> bool:
    return jax.process_index() == 0


def _reader(directory: str):
    """A CheckpointManager for restoring: it creates nothing and is never asked to save."""
    return ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(create=False))


# ----------------------------------------------------------------------------- run directory

class Checkpointer:
    """Latest-N checkpoint manager (+ a best-by-metric one) for a run directory."""

    def __init__(self, run_dir: str, keep: int = 3, async_save: bool = True):
        self.run_dir = os.path.abspath(run_dir)
        self._async = async_save
        self._saving = None  # the step of the save in flight (orbax runs one at a time)
        # The record is written from orbax's save thread once the step's files are final and
        # before the folder gets its final name: it appears together with the step.
        async_opts = (ocp.AsyncOptions(post_finalization_callback=self._record_saving_step)
                      if async_save else None)
        opts = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True,
                                            enable_async_checkpointing=async_save,
                                            async_options=async_opts)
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
        try:
            return restore_step(self._best, step, with_state=False)["meta"].get("best_value")
        except CheckpointError as err:  # the next best replaces it (keep 1)
            log.warning("%s; the next validation replaces it", err)
            return None

    def _record_saving_step(self):
        if self._saving is None or not _is_primary():
            return
        directory = str(self._latest.directory)
        pending = glob.glob(os.path.join(glob.escape(directory), f"{self._saving}{_ORBAX_TMP}*"))
        try:
            write_integrity_record(pending[0] if len(pending) == 1
                                   else os.path.join(directory, str(self._saving)))
        except OSError as err:  # the step stays restorable, unverified (with a warning)
            log.warning("checkpoint step %s: no integrity record written (%s)", self._saving, err)

    def save(self, step: int, state, meta: dict):
        """Saves the state (async) and its JSON record at `step`."""
        self._latest.wait_until_finished()  # one save in flight: `_saving` names it
        self._saving = step
        self._latest.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)), force=True)
        if not self._async:
            self._record_saving_step()

    def save_if_best(self, step: int, state, meta: dict, value: float) -> bool:
        """Keeps `state` as the best checkpoint when `value` (lower is better) improves."""
        if self._best_value is not None and not value < self._best_value:
            return False
        self._best_value = float(value)
        meta = dict(meta, best_value=float(value))
        self._best.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)), force=True)
        self._best.wait_until_finished()
        if _is_primary():
            write_integrity_record(os.path.join(str(self._best.directory), str(step)))
        return True

    def latest_step(self) -> Optional[int]:
        self._latest.wait_until_finished()
        return self._latest.latest_step()

    def restore(self, abstract_state, step: Optional[int] = None, best: bool = False):
        """-> (state, meta) from the given step or the best checkpoint (CheckpointError when it
        is damaged), or by default from the newest intact step (a warning per newer step that
        is not)."""
        mngr = self._best if best else self._latest
        mngr.wait_until_finished()
        if step is None and not best:
            state, meta, _, skipped = restore_newest_intact(mngr, abstract_state)
            for _, reason in skipped:
                log.warning("%s; using an older step", reason)
            return state, meta
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {mngr.directory}")
        out = restore_step(mngr, step, abstract_state)
        return out["state"], out["meta"]

    def discard(self, step: int, reason: str) -> list[str]:
        """Sets the checkpoints of `step` (latest and best) aside (`set_aside`); -> new paths."""
        self.wait()
        moved = []
        for mngr in (self._latest, self._best):
            if step in mngr.all_steps():
                if _is_primary():
                    moved.append(set_aside(str(mngr.directory), step, reason))
                mngr.reload()
        self._best_value = self._read_best_value()
        return moved

    def wait(self):
        self._latest.wait_until_finished()
        self._best.wait_until_finished()

    def close(self):
        self._latest.close()
        self._best.close()


def resume_state(run_dir: str, abstract_state):
    """Restores the newest intact step of ``<run_dir>/checkpoints`` without writing anything
    -> (state, meta, skipped [(step, reason)]): the caller sets the skipped ones aside once
    the run is committed to the directory."""
    mngr = _reader(os.path.join(os.path.abspath(run_dir), "checkpoints"))
    try:
        state, meta, _, skipped = restore_newest_intact(mngr, abstract_state)
    finally:
        mngr.close()
    return state, meta, skipped


def saved_steps(run_dir: str, subs=("checkpoints", "best")) -> list[int]:
    """The completed checkpoint steps in ``<run_dir>/checkpoints`` and ``<run_dir>/best``
    (sorted, without opening orbax: step folders are named by their step; a save in progress
    is a temporary folder with a suffix, a step set aside has one too)."""
    steps = set()
    for sub in subs:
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


def _restore_user_checkpoint(path: str, abstract_state, with_state: bool) -> dict:
    """`restore_step` of a --checkpoint (its newest step unless it names one); a damaged one
    is refused (CheckpointError), never replaced by an older step behind the user's back."""
    directory, step = find_checkpoint(path)
    mngr = _reader(directory)
    try:
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"--checkpoint={path}: no checkpoint steps in {directory}")
        return restore_step(mngr, step, abstract_state, with_state=with_state)
    finally:
        mngr.close()


def load_for_inference(path: str, abstract_state=None):
    """Restores a state from a run directory / checkpoint folder; also returns the record.
    abstract_state None restores the saved structure as it is (dicts and arrays)."""
    out = _restore_user_checkpoint(path, abstract_state, with_state=True)
    return out["state"], out["meta"]


def load_trained(path: str):
    """-> (config, variables) of a trained network: a jaxdepth run directory / checkpoint
    folder (`load_for_inference`: verified, a damaged one refused) or a Monodepth2 weights
    folder (`models.pretrained.load_monodepth2_folder`)."""
    if pretrained.is_monodepth2_folder(path):
        info = pretrained.load_monodepth2_folder(path)
        return weights_folder_config(info), info["variables"]
    state, record = load_for_inference(path)
    return (Config.from_dict(record["config"]),
            {"params": state["params"], "batch_stats": state["batch_stats"]})


def read_record(path: str) -> dict:
    """The JSON record (config, step, metrics) of a checkpoint, without restoring arrays."""
    return _restore_user_checkpoint(path, None, with_state=False)["meta"]
