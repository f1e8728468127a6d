"""Synthetic indoor scenes in the ScanNet export layout, read back through the ScanNet
reader: the files follow SensReader's layout, the protocol finds sources for every target but
the first, the GT depth back-projected with the GT poses lies on the GT mesh, warping a
source with poses_gt reproduces the target, and fusing the GT depth rebuilds the mesh."""
import json
import os
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest
import trimesh

from jaxdepth.config import sections
from jaxdepth.data import scannet
from jaxdepth.data.synthetic import ambiguous
from jaxdepth.data.synthetic import indoor as synthetic_scannet
from jaxdepth.data.synthetic import render
from jaxdepth.data.synthetic import textures as tx
from jaxdepth.recon import metrics, tsdf
from training_fixtures import REPO, subprocess_env

W, H, FRAMES = 96, 64, 41


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("indoor"))
    synthetic_scannet.write_indoor_dataset(root, num_scenes=2, frames_per_scene=FRAMES,
                                           width=W, height=H, seed=3, val_scenes=1,
                                           progress=False)
    return root


def load_scene_files(folder):
    """Independent reader: numpy / OpenCV straight from the files."""
    n = len(os.listdir(os.path.join(folder, "color")))
    poses = np.stack([np.loadtxt(os.path.join(folder, "pose", f"{i}.txt")) for i in range(n)])
    depth = np.stack([cv2.imread(os.path.join(folder, "depth", f"{i}.png"),
                                 cv2.IMREAD_UNCHANGED) for i in range(n)])
    K = np.loadtxt(os.path.join(folder, "intrinsic", "intrinsic_depth.txt"))[:3, :3]
    return poses, depth.astype(np.float64) / 1000.0, K


def backproject(depth, K, pose):
    ys, xs = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
    cam = np.stack([(xs - K[0, 2]) / K[0, 0] * depth, (ys - K[1, 2]) / K[1, 1] * depth,
                    depth], -1).reshape(-1, 3)
    cam = cam[cam[:, 2] > 0]
    return cam @ pose[:3, :3].T + pose[:3, 3]


def test_layout_and_scene_lists(root):
    train = scannet.read_scene_list(os.path.join(root, "splits", "scannetv2_train.txt"))
    val = scannet.read_scene_list(os.path.join(root, "splits", "scannetv2_val.txt"))
    assert [n for n, _ in train] == ["scene0000_00"] and [n for n, _ in val] == ["scene0001_00"]
    folder = os.path.join(root, "scene0000_00")
    for sub in ("color/0.jpg", "depth/40.png", "pose/40.txt", "intrinsic/intrinsic_color.txt",
                "intrinsic/extrinsic_depth.txt", "scene0000_00_vh_clean_2.ply"):
        assert os.path.isfile(os.path.join(folder, sub)), sub
    depth = cv2.imread(os.path.join(folder, "depth", "5.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (H, W) and depth.min() > 300
    assert cv2.imread(os.path.join(folder, "color", "5.jpg")).shape == (H, W, 3)


def test_protocol_sources_follow_the_rule(root):
    ds = scannet.ScanNetDataset(root, scenes=["scene0000_00", "scene0001_00"], height=H,
                                width=W)
    # Targets 0, 10, 20, 30, 40 per scene: only frame 0 (nothing before it) and 40 (nothing
    # 5 cm after it) may lack a source.
    assert ds.stats["targets"] == 10 and ds.stats["skipped_no_source"] <= 4 and len(ds) >= 6
    for i in range(len(ds)):
        name, (t, back, fwd) = ds.sample_frames(i)
        poses, _, _ = load_scene_files(os.path.join(root, name))
        assert back < t < fwd
        for s in (back, fwd):
            rel = np.linalg.inv(poses[s]) @ poses[t]
            angle = np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
            assert 0.05 <= np.linalg.norm(rel[:3, 3]) <= 0.10 and angle <= 5.0
        sample = ds[i]
        np.testing.assert_allclose(sample["poses_gt"][1], np.linalg.inv(poses[back]) @ poses[t],
                                   atol=1e-5)


def gt_points_to_mesh(root):
    """Points back-projected from four frames' GT depth of scene0001_00 and their distances
    to its GT mesh."""
    folder = os.path.join(root, "scene0001_00")
    poses, depth, K = load_scene_files(folder)
    mesh = trimesh.load(os.path.join(folder, "scene0001_00_vh_clean_2.ply"), process=False)
    pts = np.concatenate([backproject(depth[i], K, poses[i]) for i in (0, 13, 27, 40)])
    return pts, metrics.point_to_mesh_distance(pts, mesh, max_distance=0.5)


def test_gt_depth_lands_on_the_gt_mesh(root):
    _, dist = gt_points_to_mesh(root)
    print(f"GT depth to GT mesh: median {1000 * np.median(dist):.2f} mm, 99th percentile "
          f"{1000 * np.percentile(dist, 99):.2f} mm")
    assert np.median(dist) < 0.01 and np.percentile(dist, 99) < 0.02


def test_warping_a_source_with_poses_gt_reproduces_the_target(root):
    ds = scannet.ScanNetDataset(root, scenes=["scene0000_00"], height=H, width=W)
    sample = ds[0]
    img, K, T, depth = sample["images"], sample["K"], sample["poses_gt"], sample["depth_gt"]
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    cam = np.stack([(xs - K[0, 2]) / K[0, 0] * depth, (ys - K[1, 2]) / K[1, 1] * depth, depth],
                   -1)
    for j in (1, 2):
        src = cam @ T[j, :3, :3].T + T[j, :3, 3]
        u = (K[0, 0] * src[..., 0] / src[..., 2] + K[0, 2]).astype(np.float32)
        v = (K[1, 1] * src[..., 1] / src[..., 2] + K[1, 2]).astype(np.float32)
        warped = cv2.remap(img[j], u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        inside = (u > 1) & (u < W - 2) & (v > 1) & (v < H - 2)
        err = np.abs(warped - img[0]).mean(-1)[inside].mean()
        ident = np.abs(img[j] - img[0]).mean(-1)[inside].mean()
        print(f"source {j}: warped error {err:.4f}, identity error {ident:.4f}")
        assert err < 0.5 * ident and err < 0.03


def test_fusing_gt_depth_rebuilds_the_gt_mesh(root):
    folder = os.path.join(root, "scene0000_00")
    poses, depth, K = load_scene_files(folder)
    mesh = tsdf.fuse(depth[::10], poses[::10], K)
    gt = trimesh.load(os.path.join(folder, "scene0000_00_vh_clean_2.ply"), process=False)
    p, r, f = metrics.mesh_prf(mesh, gt, eps=0.05)
    print(f"GT-depth fusion of every 10th frame: precision {p:.4f} recall {r:.4f} F {f:.4f}")
    assert f > 0.9


def test_make_synthetic_indoor_cli_is_deterministic(root, tmp_path):
    out = tmp_path / "cli"
    res = subprocess.run([sys.executable, "bin/make_synthetic.py", f"--out={out}",
                          "--kind=indoor", "--num_sequences=2", "--frames=41", f"--width={W}",
                          f"--height={H}", "--val_sequences=1", "--seed=3", "--progress=false"],
                         cwd=REPO, env=subprocess_env(), capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    for rel in ("scene0001_00/pose/17.txt", "scene0001_00/depth/17.png",
                "splits/scannetv2_val.txt"):
        assert (out / rel).read_bytes() == open(os.path.join(root, rel), "rb").read(), rel


# ------------------------------------------------------------------ the ambiguous room style

@pytest.fixture(scope="module")
def ambiguous_root(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("indoor_ambiguous"))
    synthetic_scannet.write_indoor_dataset(root, num_scenes=2, frames_per_scene=FRAMES,
                                           width=W, height=H, seed=3, val_scenes=1,
                                           room_style="ambiguous", progress=False)
    return root


def rooms(style, seed=3, count=4):
    """[(scene, size, furniture, pieces, rng after the room)] of scenes 0..count-1, as
    `write_scene` builds them."""
    out = []
    for index in range(count):
        rng = np.random.default_rng([seed, index, 7])
        out.append(synthetic_scannet.build_room(rng, tx.default_atlas(), style) + (rng,))
    return out


def files_of(folder):
    return {os.path.relpath(os.path.join(d, f), folder): open(os.path.join(d, f), "rb").read()
            for d, _, names in os.walk(folder) for f in names}


def distance_to_boxes(xy, boxes):
    """(N,) horizontal distance of positions (N, 2) to the nearest of the boxes [(lo, hi)]."""
    out = np.full(len(xy), np.inf)
    for lo, hi in boxes:
        dx = np.maximum(np.maximum(lo[0] - xy[:, 0], xy[:, 0] - hi[0]), 0)
        dy = np.maximum(np.maximum(lo[1] - xy[:, 1], xy[:, 1] - hi[1]), 0)
        out = np.minimum(out, np.hypot(dx, dy))
    return out


def on_box(points, lo, hi, tol=0.01):
    """(P,) bool: the point lies on the surface of the box [lo, hi] (within tol)."""
    inside = np.all((points > lo - tol) & (points < hi + tol), 1)
    face = np.min(np.minimum(np.abs(points - lo), np.abs(points - hi)), 1) < tol
    return inside & face


def test_style_names_agree_between_config_and_generator():
    assert sections.ROOM_STYLES == synthetic_scannet.ROOM_STYLES
    with pytest.raises(ValueError, match="room_style='fancy'"):
        synthetic_scannet.write_indoor_dataset("unused", room_style="fancy")


def test_default_style_is_plain_and_writes_the_same_files(root, tmp_path):
    # the style argument omitted (the `root` fixture) and given as "plain": the same bytes
    synthetic_scannet.write_indoor_dataset(str(tmp_path), num_scenes=2, frames_per_scene=FRAMES,
                                           width=W, height=H, seed=3, val_scenes=1,
                                           room_style="plain", progress=False)
    omitted, plain = files_of(root), files_of(str(tmp_path))
    assert sorted(omitted) == sorted(plain) and len(omitted) == 2 * (4 * FRAMES + 5) + 2
    for rel in omitted:
        assert omitted[rel] == plain[rel], rel
    rng = np.random.default_rng([3, 0, 7])
    scene, size, furniture, pieces = synthetic_scannet.build_room(rng, tx.default_atlas())
    assert pieces == []
    (_, size_p, furniture_p, _, _), = rooms("plain", count=1)
    np.testing.assert_array_equal(size, size_p)
    assert all((a == c).all() and (b == d).all()
               for (a, b), (c, d) in zip(furniture, furniture_p, strict=True))


def test_ambiguous_rooms_are_the_plain_rooms_plus_pieces():
    kinds, same = set(), 0
    for (sc_p, size_p, furn_p, _, rng_p), (sc, size, furn, pieces, rng) in zip(
            rooms("plain"), rooms("ambiguous")):
        np.testing.assert_array_equal(size, size_p)
        n = len(furn_p)
        assert len(furn) == n + len(pieces) and len(pieces) >= 4
        assert all((a == c).all() and (b == d).all() for (a, b), (c, d) in zip(furn[:n], furn_p))
        assert all((p.lo == lo).all() and (p.hi == hi).all()
                   for p, (lo, hi) in zip(pieces, furn[n:]))
        kinds |= {p.kind for p in pieces}
        # every piece inside the room, on or above the floor, under the ceiling
        for p in pieces:
            assert (p.lo >= -1e-9).all() and (p.hi <= size + 1e-9).all() and (p.hi > p.lo).all()
        # door jambs take their wall's own look; the wall slabs are the scene's first boxes
        for p in pieces:
            if p.kind == "door_jamb":
                wall = 0 if p.lo[1] == 0 else 1 if p.hi[1] == size[1] else 2 if p.lo[0] == 0 \
                    else 3
                k = next(i for i in range(sc.num_prims) if np.allclose(sc.prim_a[i], p.lo)
                         and np.allclose(sc.prim_b[i], p.hi))
                assert sc.prim_look[k] == sc.prim_look[wall]
        # the camera paths agree where the plain one keeps 0.45 m from the pieces too
        poses, poses_p = (synthetic_scannet.camera_trajectory(g, size, f, FRAMES)
                          for g, f in ((rng, furn), (rng_p, furn_p)))
        standing = [(p.lo, p.hi) for p in pieces if p.hi[2] >= 0.05]
        if distance_to_boxes(poses_p[:, :2, 3], standing).min() >= 0.45:
            np.testing.assert_array_equal(poses, poses_p)
            same += 1
    assert same >= 1
    assert kinds == {"door_jamb", "door_leaf", "blank_box", "dark_panel", "dark_furniture",
                     "pillar"}


def test_pillars_stand_free_and_the_camera_keeps_clear_of_them():
    free = 0
    for _, size, furniture, pieces, rng in rooms("ambiguous", seed=0, count=6):
        pillars = [p for p in pieces if p.kind == "pillar"]
        assert pillars
        poses = synthetic_scannet.camera_trajectory(rng, size, furniture, FRAMES)
        for p in pillars:
            assert p.lo[2] == 0 and p.hi[2] == size[2]            # floor to ceiling
            to_wall = min(p.lo[0], p.lo[1], size[0] - p.hi[0], size[1] - p.hi[1])
            free += to_wall >= 0.2
            assert distance_to_boxes(poses[:, :2, 3], [(p.lo, p.hi)]).min() >= 0.45
    assert free >= 6          # the first pillar of each room stands free


def test_blank_box_shows_within_a_few_percent_of_its_wall():
    ratios = []
    for sc, size, _, pieces, _ in rooms("ambiguous"):
        for p in pieces:
            if p.kind != "blank_box":
                continue
            # The wall it stands against: at 0 (side +1) or at the room's size (side -1) on
            # axis x or y. Look straight at the box front from 1.2 m, the camera at the box's
            # top: the lower half of the image is the box front, the upper half the wall.
            axis, side = next((ax, s) for ax in (0, 1) for s in (1, -1)
                              if (p.lo[ax] == 0 if s == 1 else p.hi[ax] == size[ax]))
            front = p.hi[axis] if side == 1 else p.lo[axis]
            eye = 0.5 * (p.lo + p.hi)
            eye[axis], eye[2] = front + side * 1.2, p.hi[2]
            view = np.zeros(2)
            view[axis] = -side
            pose = synthetic_scannet.look_pose(eye, np.arctan2(view[1], view[0]), 0.0, 0.0)
            K = synthetic_scannet.intrinsics(W, H)
            out = render.render(sc, pose, K, W, H)
            pts = backproject(out["depth"].astype(np.float64), K, pose)
            img = out["image"].reshape(-1, 3)[out["depth"].ravel() > 0]
            other = 1 - axis
            span = (pts[:, other] > p.lo[other] + 0.02) & (pts[:, other] < p.hi[other] - 0.02)
            box = span & (np.abs(pts[:, axis] - front) < 0.005) & (pts[:, 2] < p.hi[2] - 0.02)
            wall_at = 0.0 if side == 1 else size[axis]
            wall = span & (np.abs(pts[:, axis] - wall_at) < 0.005) & (pts[:, 2] > p.hi[2] + 0.02)
            assert box.sum() > 50 and wall.sum() > 50
            ratios.append(img[box].mean(0) / img[wall].mean(0))
    ratios = np.array(ratios)
    print("box / wall colour ratios:", np.round(ratios, 4).tolist())
    assert len(ratios) >= 2
    assert (np.abs(ratios - 1) < 0.07).all() and (np.abs(ratios - 1) > 0.005).any(1).all()


def test_ambiguous_gt_depth_lands_on_the_gt_mesh_pieces_included(ambiguous_root):
    pts, dist = gt_points_to_mesh(ambiguous_root)
    (_, _, _, pieces, _), = rooms("ambiguous", count=2)[1:]
    on_pieces = np.any([on_box(pts, p.lo, p.hi) for p in pieces], 0)
    print(f"GT depth to GT mesh: median {1000 * np.median(dist):.2f} mm, 99th percentile "
          f"{1000 * np.percentile(dist, 99):.2f} mm; {100 * on_pieces.mean():.1f} % of the "
          "points on the pieces")
    assert np.median(dist) < 0.01 and np.percentile(dist, 99) < 0.02
    assert on_pieces.mean() > 0.05 and np.percentile(dist[on_pieces], 99) < 0.02


def test_ambiguous_style_is_deterministic_from_the_seed(ambiguous_root, tmp_path):
    synthetic_scannet.write_scene(str(tmp_path), 1, num_frames=FRAMES, width=W, height=H,
                                  seed=3, room_style="ambiguous")
    again, first = files_of(str(tmp_path / "scene0001_00")), \
        files_of(os.path.join(ambiguous_root, "scene0001_00"))
    assert sorted(again) == sorted(first)
    assert all(again[rel] == first[rel] for rel in first)
    a, b = rooms("ambiguous", seed=3, count=1)[0][3], rooms("ambiguous", seed=4, count=1)[0][3]
    assert [p.kind for p in a] != [p.kind for p in b] or any(
        not np.array_equal(p.lo, q.lo) for p, q in zip(a, b))


def test_make_synthetic_room_style_flag_and_manifest(ambiguous_root, tmp_path):
    out = tmp_path / "cli"
    res = subprocess.run([sys.executable, "bin/make_synthetic.py", f"--out={out}",
                          "--kind=indoor", "--num_sequences=2", "--frames=41", f"--width={W}",
                          f"--height={H}", "--val_sequences=1", "--seed=3", "--progress=false",
                          "--room_style=ambiguous"],
                         cwd=REPO, env=subprocess_env(), capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    for rel in ("scene0001_00/depth/17.png", "scene0001_00/scene0001_00_vh_clean_2.ply"):
        assert (out / rel).read_bytes() == open(os.path.join(ambiguous_root, rel), "rb").read()
    manifest = json.loads((out / "synthetic.json").read_text())
    assert manifest["settings"]["room_style"] == "ambiguous"


def test_training_config_generates_its_room_style(tmp_path):
    from jaxdepth.config import Config, ConfigError, replace, validate
    from jaxdepth.training.datasets import ensure_synthetic

    data = dict(dataset="synthetic_scannet", data_path=str(tmp_path / "cfg"),
                synthetic_sequences=2, synthetic_frames=21, synthetic_width=W,
                synthetic_height=H, synthetic_room_style="ambiguous")
    ensure_synthetic(replace(Config(), data=data, run=dict(seed=3)), progress=False)
    synthetic_scannet.write_indoor_dataset(str(tmp_path / "direct"), num_scenes=2,
                                           frames_per_scene=21, width=W, height=H, seed=3,
                                           val_scenes=1, room_style="ambiguous",
                                           progress=False)
    generated = files_of(str(tmp_path / "cfg"))
    manifest = json.loads((tmp_path / "cfg" / "synthetic.json").read_text())
    assert manifest["kind"] == "indoor" and manifest["settings"]["room_style"] == "ambiguous"
    assert {k: v for k, v in generated.items() if k != "synthetic.json"} == \
        files_of(str(tmp_path / "direct"))
    with pytest.raises(ConfigError, match="--synthetic_room_style=ambiguous: .*--dataset=kitti"):
        validate(replace(Config(), data=dict(synthetic_room_style="ambiguous")))
    # a folder of the other style is refused, not silently trained on
    plain = replace(Config(), data=dict(data, synthetic_room_style="plain"), run=dict(seed=3))
    with pytest.raises(ConfigError, match=r"--synthetic_room_style=plain: --data_path=.*cfg "
                       r"holds ambiguous rooms"):
        ensure_synthetic(plain, progress=False)
    unrecorded = replace(Config(), data=dict(data, data_path=str(tmp_path / "direct")))
    with pytest.raises(ConfigError, match="--synthetic_room_style=ambiguous: .* holds plain"):
        ensure_synthetic(unrecorded, progress=False)


# ------------------------------------------------------------------ material ids

def material_points(root, scene_index):
    """(points (P, 3) world, ids (P,)) of every 4th frame of a scene: the GT depth
    back-projected (independent reader) and the material PNG's ids at the same pixels."""
    folder = os.path.join(root, synthetic_scannet.scene_name(scene_index))
    poses, depth, K = load_scene_files(folder)
    pts, ids = [], []
    for i in range(0, len(poses), 4):
        mat = cv2.imread(os.path.join(folder, "material", f"{i}.png"), cv2.IMREAD_UNCHANGED)
        assert mat.dtype == np.uint8 and mat.shape == depth[i].shape
        pts.append(backproject(depth[i], K, poses[i]))
        ids.append(mat[depth[i] > 0])
    return np.concatenate(pts), np.concatenate(ids)


@pytest.mark.parametrize("style", ["plain", "ambiguous"])
def test_material_ids_label_the_surface_each_pixel_shows(root, ambiguous_root, style):
    """Back-projected with the GT depth, a pixel labelled floor lies on the floor plane, a
    wall's on a wall plane, furniture's on a furniture box, a piece's on a piece of its
    kind; these camera paths never look up to the ceiling."""
    names = synthetic_scannet.MATERIALS
    seen = set()
    for index, (_, size, furniture, pieces, _) in enumerate(rooms(style, count=2)):
        pts, ids = material_points(root if style == "plain" else ambiguous_root, index)
        seen |= {names[i] for i in np.unique(ids)}
        assert 0 not in ids                   # a closed room: every pixel sees a surface
        floor = ids == names.index("floor")
        assert floor.mean() > 0.05 and np.percentile(np.abs(pts[floor, 2]), 99) < 0.005
        walls = np.isin(ids, [names.index("wall_blank"), names.index("wall_textured")])
        to_wall = np.min(np.abs(np.stack([pts[:, 0], size[0] - pts[:, 0], pts[:, 1],
                                          size[1] - pts[:, 1]])), 0)
        assert walls.mean() > 0.1 and np.percentile(to_wall[walls], 99) < 0.005
        boxes = np.isin(ids, [names.index(n) for n in ("furniture_textured",
                                                        "furniture_blank", "poster", "rug")])
        if boxes.any():
            on = np.any([on_box(pts[boxes], lo, hi) for lo, hi in furniture], 0)
            assert on.mean() > 0.99
        for kind in {names[i] for i in np.unique(ids)} & set(ambiguous.PIECE_KINDS):
            sel = ids == names.index(kind)
            on = np.any([on_box(pts[sel], p.lo, p.hi) for p in pieces if p.kind == kind], 0)
            assert on.mean() > 0.99, (kind, on.mean())
    assert "furniture_textured" in seen
    kinds = seen & set(ambiguous.PIECE_KINDS)
    assert (len(kinds) >= 2) if style == "ambiguous" else not kinds, kinds


def test_scannet_reader_reads_the_material_ids(root, tmp_path):
    scene = scannet.ScanNetScene(os.path.join(root, "scene0000_00"))
    assert scene.has_materials
    ids = scene.read_material(5)
    assert ids.dtype == np.int32 and ids.shape == (H, W)
    raw = cv2.imread(scene.material_path(5), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(ids, raw)
    copy = shutil.copytree(scene.path, tmp_path / scene.name)   # the fixture stays whole
    os.remove(copy / "material" / "5.png")
    with pytest.raises(scannet.MissingFrameError, match="material"):
        scannet.ScanNetScene(copy).read_material(5)
