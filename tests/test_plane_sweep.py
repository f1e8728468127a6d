"""bin/plane_sweep.py: the ground-truth-pose plane sweep (the ceiling of a two-frame cost
volume) reads metric depth off the tests' synthetic frames, at full and at 1/4 resolution,
and only with the pose the right way round."""
import json

import jax.numpy as jnp
import pytest
from absl import app

from training_fixtures import make_dataset

from jaxdepth import cost_volume
from jaxdepth.config.evaluation import PlaneSweepFlags
from jaxdepth.evaluation import commands
from jaxdepth.evaluation import multiframe as mfe
from jaxdepth.evaluation.depth import ground_truth
from jaxdepth.evaluation.protocol import evaluate_predictions


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("sweep_data"))


def test_sweep_with_the_true_poses_is_metric(data, tmp_path):
    split = data / "splits" / "test_files.txt"
    out = tmp_path / "sweep.json"
    commands.plane_sweep(PlaneSweepFlags(data_path=str(data), split_file=str(split), height=64,
                                         width=192, strides=("1", "4"), output=str(out),
                                         progress=False))
    res = json.loads(out.read_text())
    full, quarter = res["rows"]["1/1: 64x192 (none)"], res["rows"]["1/4: 16x48 (none)"]
    # Metric from the true poses alone: the depth's scale is the ground truth's at both
    # resolutions (K scaled wrongly for the 1/4 images would put it off by ~4x).
    assert 0.8 < full["scale_ratio_median"] < 1.25
    assert 0.8 < quarter["scale_ratio_median"] < 1.25
    # The full-resolution sweep sees more parallax between hypotheses than the 1/4 one.
    assert full["a1"] > quarter["a1"] + 0.05
    assert res["observed_fraction"]["1/1: 64x192"] > 0.8


def test_the_inverted_pose_reads_nothing(data, monkeypatch):
    split = str(data / "splits" / "test_files.txt")
    gts = ground_truth(str(data), split, "velodyne")

    def a1(volumes):
        _, masked, argmins, observed = mfe.cost_volume_ground_truth(gts, volumes)
        return evaluate_predictions(masked, argmins, "garg", "none")["a1"], observed

    right, right_obs = a1(mfe.gt_pose_plane_sweep(str(data), split, (64, 192), stride=1,
                                                  progress=False))
    build = cost_volume.build_cost_volume
    monkeypatch.setattr(cost_volume, "build_cost_volume",
                        lambda t, lk, K, T, d: build(t, lk, K, jnp.linalg.inv(T), d))
    wrong, wrong_obs = a1(mfe.gt_pose_plane_sweep(str(data), split, (64, 192), stride=1,
                                                  progress=False))
    # Looking the wrong way, nearly no pixel stays in view for every hypothesis.
    assert right_obs > 0.8 > 0.1 > wrong_obs
    assert right > 2 * wrong


def test_bad_strides_name_the_flag():
    with pytest.raises(app.UsageError, match="--strides=4,x"):
        PlaneSweepFlags(data_path="d", split_file="s", strides=("4", "x")).stride_values
    with pytest.raises(app.UsageError, match="--strides=0"):
        PlaneSweepFlags(data_path="d", split_file="s", strides=("0",)).stride_values
