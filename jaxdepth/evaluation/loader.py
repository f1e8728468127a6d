"""The one evaluation loader: test-time samples of a split (no augmentation, in split order,
the last partial batch kept) at the size the model predicts at, with what the method's
`predict_batch` reads from a batch (`Method.loader_options`: the planes' superpixels)."""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

from jaxdepth.data.kitti import KITTIOdometryDataset, KITTIRawDataset
from jaxdepth.data.loader import BatchLoader


def eval_dataset(data_path: str, size: Tuple[int, int], split_file: Optional[str] = None, *,
                 split_lines=None, method=None, frame_ids: Sequence[int] = (0,),
                 img_ext: str = "", odometry: bool = False, **options):
    """A test-time KITTI raw (or, with odometry, KITTI odometry) dataset of a split file or of
    `split_lines`, images resized to size = (height, width).

    method: adds its `loader_options()`; img_ext "" detects the extension; options: further
    dataset arguments (load_material, load_depth_gt, load_poses, check_files ...)."""
    cls = KITTIOdometryDataset if odometry else KITTIRawDataset
    height, width = size
    extra = method.loader_options() if method is not None else {}
    return cls(data_path, split_lines=split_lines, split_file=split_file, height=height,
               width=width, frame_ids=tuple(frame_ids), img_ext=img_ext or None,
               is_train=False, **extra, **options)


def ordered_batches(dataset, batch_size: int = 4, num_threads: int = 2) -> BatchLoader:
    """Every sample of `dataset` once, in order, in batches of `batch_size` (the last one
    smaller)."""
    return BatchLoader(dataset, batch_size, shuffle=False, drop_last=False,
                       num_threads=num_threads)


def eval_loader(data_path: str, size: Tuple[int, int], split_file: Optional[str] = None, *,
                batch_size: int = 4, num_threads: int = 2, **dataset_options) -> BatchLoader:
    """`ordered_batches` of `eval_dataset(data_path, size, split_file, **dataset_options)`."""
    return ordered_batches(eval_dataset(data_path, size, split_file, **dataset_options),
                           batch_size, num_threads)
