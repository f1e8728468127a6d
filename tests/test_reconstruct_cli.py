"""Training with ground-truth poses (no pose network) on synthetic ScanNet-layout rooms, and
`bin/reconstruct.py` end to end: meshes, table, CSV / markdown / JSON, curves, the uncertainty
sweep keeping the requested fractions of pixels, and clear errors for bad inputs."""
import csv
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from jaxdepth.config import ConfigError, replace, validate
from training_fixtures import BATCH, HEIGHT, REPO, WIDTH, subprocess_env, tiny_config


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    from jaxdepth.data.synthetic import indoor as synthetic_scannet

    root = str(tmp_path_factory.mktemp("indoor_recon"))
    synthetic_scannet.write_indoor_dataset(root, num_scenes=2, frames_per_scene=31,
                                           width=192, height=128, seed=5, val_scenes=1,
                                           progress=False)
    return root


def scannet_config(root, run_dir, **sections):
    cfg = tiny_config(root, run_dir)
    cfg = replace(cfg, data=dict(dataset="scannet"), model=dict(pose_source="gt", max_depth=10.0))
    return validate(replace(cfg, **sections) if sections else cfg)


@pytest.fixture(scope="module")
def md2_run(root, tmp_path_factory):
    from jaxdepth.training.loop import train

    run = tmp_path_factory.mktemp("md2_gt")
    summary = train(scannet_config(root, run, optim=dict(max_steps=1)))
    return run, summary


def test_gt_pose_training_has_no_pose_network_and_warps_with_the_gt_poses(md2_run):
    from jaxdepth.evaluation.model import load_checkpoint

    run, summary = md2_run
    assert summary["step"] == 1 and np.isfinite(summary["metrics"]["loss"])
    # Every source is 5-10 cm from its target (the protocol); an untrained pose network
    # would predict translations near 0.
    assert 0.05 <= summary["metrics"]["translation_norm"] <= 0.10
    cfg, _, variables = load_checkpoint(str(run))
    assert cfg.model.pose_source == "gt" and set(variables["params"]) == {"depth"}


def vdn_checkpoint(root, run_dir):
    """A VDN (gt poses) checkpoint at initialisation: no train step to compile."""
    import jax

    from jaxdepth.training import checkpoint as ckpt_lib, step as step_lib
    from jaxdepth import methods
    from jaxdepth.training.datasets import build_loaders
    from jaxdepth.training.loop import write_run_files

    cfg = scannet_config(root, run_dir, loss=dict(method="vdn"),
                         vdn=dict(num_samples=2, num_pseudo_inputs=2, num_test_samples=8))
    write_run_files(cfg)
    method = methods.get(cfg)
    loaders = build_loaders(cfg)
    optimizer, _ = methods.make_optimizer(cfg, loaders.steps_per_epoch)
    batch = next(iter(loaders.train.epoch(0)))
    state = step_lib.init_state(method.model, optimizer, jax.random.key(0), batch)
    ck = ckpt_lib.Checkpointer(str(run_dir), async_save=False)
    ck.save(0, state, {"step": 0, "epoch": 0, "config": json.loads(cfg.to_json()),
                       "metrics": {}})
    ck.wait()
    ck.close()
    return cfg


def run_reconstruct(*args):
    return subprocess.run([sys.executable, "bin/reconstruct.py", *map(str, args)], cwd=REPO,
                          env=subprocess_env(), capture_output=True, text=True, timeout=600)


def test_reconstruct_cli_sweeps_uncertainty_and_writes_everything(root, tmp_path):
    run = tmp_path / "vdn"
    vdn_checkpoint(root, run)
    out = tmp_path / "out"
    scene = os.path.join(root, "scene0001_00")
    res = run_reconstruct("--checkpoint", run, "--scene", scene, "--output_dir", out,
                          "--keep=100,80,50", "--max_fuse_depth=5", "--progress=false")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "depth scaling: none" in res.stdout and "precision non-increasing" in res.stdout
    for name in ("mesh_keep100.ply", "mesh_keep080.ply", "mesh_keep050.ply",
                 "mesh_gt_depth.ply", "reconstruction.csv", "reconstruction.md",
                 "reconstruction.json", "reconstruction_curves.png"):
        assert (out / name).is_file(), name
    rows = list(csv.DictReader(open(out / "reconstruction.csv")))
    assert [r["row"] for r in rows] == ["prediction"] * 3 + ["gt depth"]
    kept = [float(r["fraction_kept"]) for r in rows[:3]]
    np.testing.assert_allclose(kept, [1.0, 0.8, 0.5], atol=0.01)
    summary = json.loads((out / "reconstruction.json").read_text())
    assert summary["scaling"] == "none" and len(summary["frames"]) == 4   # 0, 10, 20, 30
    assert "ause_abs_rel" in summary["uncertainty_metrics"]
    assert float(rows[3]["fscore"]) > 0.9        # GT depth, every 10th frame, 5 cm voxels
    check = summary["pixel_check"]                # the synthetic rooms carry material ids
    assert "per-pixel check" in res.stdout and "floor" in check["materials"]
    assert np.isfinite(check["all"]["spearman"]) and check["all"]["pixel_share"] == 1.0
    shares = [r["pixel_share"] for n, r in check["materials"].items() if n != "textureless"]
    np.testing.assert_allclose(sum(shares), 1.0)


def test_posterior_probe_and_point_estimate_on_a_scannet_run(root, tmp_path):
    """bin/probe_posterior.py's probe reads a ScanNet run's scene list (not a KITTI split
    file), and --point_estimate reaches the reconstruction's summary and header."""
    from jaxdepth.evaluation import posterior
    from jaxdepth.evaluation.reconstruct import reconstruct_scene

    run = tmp_path / "vdn"
    cfg = vdn_checkpoint(root, run)
    res = posterior.probe_checkpoint(str(run), root,
                                     os.path.join(root, "splits", "scannetv2_val.txt"),
                                     max_images=2, batch_size=2)
    split = res["split"]
    assert split["images"] == 2 and res["pseudo_inputs"]["images"] == 2
    q = split["loc_quantiles"]
    assert 1 / cfg.model.max_depth <= q[0] <= q[-1] <= 1 / cfg.model.min_depth
    r = split["mode_over_location_quantiles"]
    assert 0 < r[0] <= r[-1] <= 1 + 1e-6
    out = reconstruct_scene(str(run), os.path.join(root, "scene0001_00"), str(tmp_path / "o"),
                            keep_percents=(100,), progress=False, point_estimate="location")
    assert out["point_estimate"] == "location"
    assert "depth: the posterior location" in out["table"].splitlines()[0]


def test_reconstruct_monocular_rows_without_uncertainty(root, md2_run, tmp_path):
    from jaxdepth.evaluation.reconstruct import reconstruct_scene

    run, _ = md2_run
    res = reconstruct_scene(str(run), os.path.join(root, "scene0001_00"), str(tmp_path),
                            scaling="median", max_fuse_depth=5.0, progress=False)
    assert [r["row"] for r in res["rows"]] == ["prediction", "gt depth"]
    assert "depth scaling: median" in res["table"] and "no uncertainty" in res["table"]


def test_reconstruct_errors_name_the_bad_input(root, md2_run, tmp_path):
    from jaxdepth.evaluation.reconstruct import reconstruct_scene

    run, _ = md2_run
    with pytest.raises(FileNotFoundError, match="--scene=.*no such scene folder"):
        reconstruct_scene(str(run), str(tmp_path / "nope"), str(tmp_path))
    bare = tmp_path / "scene0001_00"
    shutil.copytree(os.path.join(root, "scene0001_00"), bare)
    os.remove(bare / "scene0001_00_vh_clean_2.ply")
    with pytest.raises(FileNotFoundError, match="no ground-truth mesh .*vh_clean_2.ply"):
        reconstruct_scene(str(run), str(bare), str(tmp_path))
    with pytest.raises(FileNotFoundError, match="--checkpoint=.*no such"):
        reconstruct_scene(str(tmp_path / "missing_run"), os.path.join(root, "scene0001_00"),
                          str(tmp_path))


def test_keep_mask_keeps_the_least_uncertain_fraction():
    from jaxdepth.evaluation.reconstruct import keep_mask

    rng = np.random.default_rng(0)
    unc = rng.random((3, 8, 10))
    valid = rng.random((3, 8, 10)) > 0.2
    mask, thr = keep_mask(unc, valid, 40)
    order = np.sort(unc[valid])
    want = valid & (unc <= order[int(np.ceil(0.4 * valid.sum())) - 1])
    assert abs(mask.sum() - want.sum()) <= 1 and not (mask & ~valid).any()
    assert unc[mask].max() <= unc[valid & ~mask].min()



def _ranks(x):
    r = np.empty(len(x))
    r[np.argsort(x)] = np.arange(len(x))
    return r


def test_pixel_check_rows_against_a_loop_and_ranks():
    from jaxdepth.evaluation.reconstruct import pixel_check

    rng = np.random.default_rng(1)
    shape = (3, 12, 16)
    gt = rng.uniform(1.0, 5.0, shape) * (rng.random(shape) > 0.1)     # 0: no ground truth
    err = rng.normal(0, 0.3, shape)
    depth = gt + err
    unc = np.abs(err) + rng.uniform(0, 0.2, shape)                     # ranks the errors
    valid = rng.random(shape) > 0.15
    material = rng.integers(1, 5, shape)         # floor, ceiling, wall_textured, wall_blank
    names = ("none", "floor", "ceiling", "wall_textured", "wall_blank")
    out = pixel_check(depth, gt, unc, valid, material, names=names,
                      textureless=("ceiling", "wall_blank", "pillar"))
    sel = valid & (gt > 0)
    med = np.median(unc[sel])
    groups = {n: sel & (material == i) for i, n in enumerate(names) if i}
    groups["textureless"] = sel & np.isin(material, (2, 4))
    groups["all pixels"] = sel
    assert sorted(out["materials"]) == sorted(set(groups) - {"all pixels"})
    for name, m in groups.items():
        row = out["all"] if name == "all pixels" else out["materials"][name]
        e, g, u = np.abs(depth[m] - gt[m]), gt[m], unc[m]
        np.testing.assert_allclose(row["pixel_share"], m.sum() / sel.sum())
        np.testing.assert_allclose(row["abs_rel"], np.mean(e / g))
        np.testing.assert_allclose(row["rmse"], np.sqrt(np.mean(e ** 2)))
        np.testing.assert_allclose(row["relative_uncertainty"], np.median(u) / med)
        # Spearman = Pearson correlation of the ranks (continuous data: no ties)
        np.testing.assert_allclose(row["spearman"], np.corrcoef(_ranks(u), _ranks(e))[0, 1],
                                   rtol=1e-10)
        assert row["spearman"] > 0.5
    # without uncertainty: the error columns only; without materials: the "all" row only
    bare = pixel_check(depth, gt, None, valid)
    assert bare["materials"] == {} and "spearman" not in bare["all"]
    np.testing.assert_allclose(bare["all"]["abs_rel"], out["all"]["abs_rel"])

@pytest.mark.parametrize("changes, message", [
    (dict(model=dict(pose_source="oracle")), "--pose_source=oracle"),
    (dict(loss=dict(method="planes")), "--pose_source=gt: supported for --method"),
    (dict(scale=dict(velocity_weight=0.1)), "--velocity_weight=0"),
    (dict(data=dict(frame_ids=(0, -2, 2))), "--frame_ids=0,-2,2"),
    (dict(data=dict(dataset="scanet")), "--dataset=scanet"),
])
def test_config_errors_name_the_flag(tmp_path, changes, message):
    cfg = replace(tiny_config(tmp_path, tmp_path / "r"), data=dict(dataset="scannet"),
                  model=dict(pose_source="gt"))
    with pytest.raises(ConfigError, match=message):
        validate(replace(cfg, **changes))
