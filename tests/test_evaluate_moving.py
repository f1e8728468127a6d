"""Moving-object vs static-scene evaluation (jaxdepth.evaluation.moving) on
hand-built cases whose errors are known in closed form."""
import numpy as np
import pytest

from jaxdepth.data.synthetic.driving import MATERIAL_IDS
from jaxdepth.evaluation import moving as evm

MOVING = MATERIAL_IDS["car_moving"]
ROAD = MATERIAL_IDS["road"]


def _scene(h=16, w=24, car=(slice(4, 8), slice(6, 12)), seed=0):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(2.0, 20.0, (h, w))
    mat = np.full((h, w), ROAD, np.uint8)
    mat[car] = MOVING
    gt[car] = 30.0   # beyond the background, so that it cannot move the median's rank
    return gt, mat


def test_pixel_split_separates_a_wrong_car_from_an_exact_background():
    gt, mat = _scene()
    # prediction up to an unknown scale 3: exact on the road, the car twice too far
    depth = gt / 3.0
    depth[mat == MOVING] *= 2.0
    res = evm.moving_pixel_errors([1.0 / depth], [mat], [gt])
    static, moving = res["static scene"], res["moving objects"]
    # the car is the farthest in both maps, so the median scale is the background's: 3
    assert static["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert static["a1"] == 1.0
    assert moving["abs_rel"] == pytest.approx(1.0, rel=1e-6)      # |gt - 2 gt| / gt
    assert moving["a1"] == 0.0
    assert (moving["num_pixels"], static["num_pixels"]) == (24, 16 * 24 - 24)
    assert moving["num_images"] == static["num_images"] == 1


def test_pixel_split_averages_over_images_and_skips_images_without_both_groups():
    gt1, mat1 = _scene(seed=1)
    gt2, mat2 = _scene(seed=2)
    gt3 = gt1.copy()
    mat3 = np.full_like(mat1, ROAD)            # no moving object: skipped
    d1 = gt1.copy()
    d1[mat1 == MOVING] *= 2.0                  # abs_rel 1 on the car
    d2 = gt2.copy()
    d2[mat2 == MOVING] *= 1.5                  # abs_rel 0.5 on the car
    res = evm.moving_pixel_errors([1 / d1, 1 / d2, 1 / gt3], [mat1, mat2, mat3],
                                  [gt1, gt2, gt3])
    assert res["moving objects"]["num_images"] == 2
    assert res["moving objects"]["abs_rel"] == pytest.approx(0.75, rel=1e-6)


def test_prediction_is_resized_to_the_ground_truth():
    gt = np.full((16, 24), 10.0)
    mat = np.full((16, 24), ROAD, np.uint8)
    mat[:5, :5] = MOVING          # 25 pixels (at least min_pixels = 20)
    res = evm.moving_pixel_errors([np.full((8, 12), 0.5)], [mat], [gt])
    assert res["static scene"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)


def test_frames_with_and_without_moving_objects():
    gt, mat = _scene()
    none = np.full_like(mat, ROAD)
    tiny = none.copy()
    tiny[0, 0] = MOVING                         # 1 / 384 < 0.5 %: neither group
    has, without = evm.frames_with_moving_objects([mat, none, tiny], [gt, gt, gt])
    assert has.tolist() == [True, False, False]
    assert without.tolist() == [False, True, False]
