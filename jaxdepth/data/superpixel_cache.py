"""The offline superpixel cache of a split (bin/precompute_superpixels.py): the frames a split
names, segmented in parallel and written beside them (`superpixels` holds the segmentation and
the cache format); resumable, since matching entries are skipped without decoding the image."""
from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

from tqdm.auto import tqdm

from jaxdepth.data import io
from jaxdepth.data.kitti import KITTIRawDataset
from jaxdepth.data.splits import splits_dir
from jaxdepth.data.superpixels import (SuperpixelSettings, cache_matches, cache_path,
                                       compute_superpixels, read_cache_meta, save_cached)


def resolve_split_files(data_path: str, split: str) -> List[str]:
    """Split files named `split`: every ``*_files.txt`` in ``<data_path>/splits/<split>/`` or
    the repository's ``splits/<split>/``, else ``<data_path>/splits/<split>_files.txt`` (the
    synthetic data's ``train`` / ``val`` / ``test``)."""
    for folder in (os.path.join(data_path, "splits", split), os.path.join(splits_dir(), split)):
        if os.path.isdir(folder):
            files = sorted(os.path.join(folder, f) for f in os.listdir(folder)
                           if f.endswith("_files.txt"))
            if files:
                return files
    single = os.path.join(data_path, "splits", f"{split}_files.txt")
    if os.path.isfile(single):
        return [single]
    raise FileNotFoundError(f"--split={split}: no splits/{split}/*_files.txt under {data_path} "
                            f"or {splits_dir()}, and no {single}")


def split_image_paths(data_path: str, split_files: Sequence[str],
                      img_ext: Optional[str] = None) -> List[str]:
    """The distinct target-frame image paths of KITTI raw split files, in order."""
    paths = []
    for split_file in split_files:
        ds = KITTIRawDataset(data_path, split_file=split_file, frame_ids=(0,), img_ext=img_ext,
                             is_train=False)
        paths.extend(ds.image_path(line, 0) for line in ds.lines)
    return list(dict.fromkeys(paths))


def _precompute_one(args) -> Tuple[str, str]:
    image_path, settings = args
    save_cached(cache_path(image_path, settings.method),
                compute_superpixels(io.read_rgb(image_path), settings), settings)
    return image_path, "computed"


def precompute(image_paths: Iterable[str], settings: SuperpixelSettings, num_workers: int = 0,
               executor: str = "process", progress: bool = True) -> Dict[str, int]:
    """Computes and caches the superpixels of every image whose cache entry is missing or
    stale (resumable: matching entries are skipped without decoding the image).

    num_workers: 0 = one per CPU; executor 'process' (scikit-image holds the GIL) or 'thread'.
    Returns counts {'total', 'skipped', 'computed'}; the first failure is raised after the
    others finish, naming the image.
    """
    paths = list(image_paths)
    todo = [p for p in paths
            if not cache_matches(read_cache_meta(cache_path(p, settings.method)), settings)]
    workers = num_workers or os.cpu_count() or 1
    if executor == "process":
        pool = concurrent.futures.ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"))
    elif executor == "thread":
        pool = concurrent.futures.ThreadPoolExecutor(workers)
    else:
        raise ValueError(f"executor must be 'process' or 'thread', got {executor!r}")
    errors = []
    with pool, tqdm(total=len(todo), disable=not progress, desc=f"superpixels "
                    f"({settings.method})", unit="img") as bar:
        futures = {pool.submit(_precompute_one, (p, settings)): p for p in todo}
        for fut in concurrent.futures.as_completed(futures):
            if fut.exception() is not None:
                errors.append((futures[fut], fut.exception()))
            bar.update(1)
    if errors:
        path, err = errors[0]
        raise RuntimeError(f"{path}: superpixels failed ({err}); {len(errors)} image(s) failed, "
                           "the others are cached (rerun to resume)") from err
    return {"total": len(paths), "skipped": len(paths) - len(todo), "computed": len(todo)}
