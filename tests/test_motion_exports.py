"""Ditto and PARIS exports of a dataset with joint states, read the way their own loaders read
them (Ditto's GeoArtDatasetV0.__getitem__, PARIS's blender_paris.py and ray_utils.py: the
lines that touch our files, followed step by step) and checked against our frames."""
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image
from scipy.spatial import cKDTree

from conftest import REPO
from datagen.geometry import axis_angle

pytestmark = pytest.mark.heavy


@pytest.fixture(scope="module")
def moving(tmp_path_factory, cache_dir):
    from datagen.config import load_config
    from datagen.pipeline import RunOptions, generate

    out = tmp_path_factory.mktemp("motion") / "ds"
    cfg = load_config(REPO / "configs" / "test.yaml", [f"cache_dir={cache_dir}", "states=2", "camera.width=480",
                                                       "camera.height=270"])
    generate(cfg, out, RunOptions(progress=False))
    return out


def _export(fmt, data, out):
    r = subprocess.run([sys.executable, "-m", "datagen", "export", fmt, str(data), "--out", str(out)],
                       capture_output=True, text=True, cwd=REPO)
    return r


def _ditto_item(path, rng):
    """GeoArtDatasetV0.__getitem__'s reading of one file (no normalization, no random rotation)."""
    data = np.load(path)

    def sample_point_cloud(pc, n):
        idx = rng.choice(len(pc), n, replace=len(pc) < n)
        return pc[idx], idx

    pc_start, i0 = sample_point_cloud(data["pc_start"], 2048)
    pc_end, i1 = sample_point_cloud(data["pc_end"], 2048)
    joint_index = data["joint_index"]
    assert "syn" not in str(path)
    occ_list = [x for x in data["start_occ_list"]]
    occ_fore = occ_list.pop(int(joint_index))
    occ_back = np.zeros_like(occ_fore)
    for o in occ_list:
        occ_back += o
    occ_label = (occ_back | occ_fore).astype(bool)
    seg_label = occ_fore[occ_label]
    return {"pc_start": pc_start, "pc_end": pc_end, "pc_start_end": data["pc_start_end"][i0],
            "pc_end_start": data["pc_end_start"][i1], "seg_start": data["pc_seg_start"][i0],
            "seg_end": data["pc_seg_end"][i1], "state_start": float(data["state_start"]),
            "state_end": float(data["state_end"]), "screw_axis": data["screw_axis"],
            "screw_moment": data["screw_moment"], "joint_type": int(data["joint_type"]),
            "p_seg": data["start_p_occ"][occ_label], "seg_label": seg_label,
            "screw_point": np.cross(data["screw_axis"], data["screw_moment"])}


def _seen_at_end(ds, split, scene, points):
    """Whether each world point is on the surface some camera sees at the end state (depth within 1 cm)."""
    seen = np.zeros(len(points), bool)
    for ref in ds.frames(split):
        f = ds.load(ref)
        if ref.scene != scene or f.state != 1:
            continue
        W = np.linalg.inv(f.world_from_camera)
        cam = points @ W[:3, :3].T + W[:3, 3]
        u = np.rint(f.K[0, 0] * cam[:, 0] / cam[:, 2] + f.K[0, 2]).astype(int)
        v = np.rint(f.K[1, 1] * cam[:, 1] / cam[:, 2] + f.K[1, 2]).astype(int)
        H, Wd = f.depth.shape
        ok = (cam[:, 2] > 0) & (u >= 0) & (u < Wd) & (v >= 0) & (v < H)
        d = np.zeros(len(points))
        d[ok] = f.depth[v[ok], u[ok]]
        seen |= ok & (np.abs(d - cam[:, 2]) < 0.01)
    return seen


def test_ditto_files_read_as_ditto_reads_them_and_carry_the_moving_part_onto_the_end_state(moving, tmp_path):
    from datagen.io import Dataset

    r = _export("ditto", moving, tmp_path / "ditto")
    assert r.returncode == 0, r.stderr[-2000:]
    files = sorted((tmp_path / "ditto").glob("*/scenes/*.npz"))
    assert files and f"{len(files)} files" in r.stdout
    ds, rng, gaps = Dataset(moving), np.random.default_rng(0), []
    for path in files:
        item = _ditto_item(path, rng)
        m = item["seg_start"] > 0
        assert m.any() and item["seg_label"].any() and not item["seg_label"].all()
        # the convention: rotate by state_end - state_start about screw_axis through cross(axis, moment)
        delta, a, pt = item["state_end"] - item["state_start"], item["screw_axis"], item["screw_point"]
        x = item["pc_start"][m].astype(float)
        want = (x - pt) @ axis_angle(a, delta).T + pt if item["joint_type"] == 0 else x + a * delta
        assert np.abs(want - item["pc_start_end"][m]).max() < 1e-4
        assert np.allclose(item["pc_start_end"][~m], item["pc_start"][~m])  # the rest stays
        back = item["pc_end_start"][item["seg_end"] > 0].astype(float)
        fwd = (back - pt) @ axis_angle(a, delta).T + pt if item["joint_type"] == 0 else back + a * delta
        assert np.abs(fwd - item["pc_end"][item["seg_end"] > 0]).max() < 1e-4
        split, name = path.parts[-3], path.stem
        carried = item["pc_start_end"][m].astype(float)
        seen = _seen_at_end(ds, split, name.split("_")[0], carried)
        gaps.append(cKDTree(np.load(path)["pc_end"]).query(carried[seen])[0])
    median_mm = float(np.median(np.concatenate(gaps)) * 1000)
    assert median_mm <= 5.0, median_mm


def test_paris_views_cast_rays_onto_our_points_and_trans_json_moves_the_part(moving, tmp_path):
    from datagen.io import Dataset

    r = _export("paris", moving, tmp_path / "paris")
    assert r.returncode == 0, r.stderr[-2000:]
    ds = Dataset(moving)
    folders = sorted(p.parent for p in (tmp_path / "paris").glob("*/*/trans.json"))
    assert folders
    for folder in folders:
        split, (scene, inst) = folder.parts[-2], folder.name.split("_")
        trans = json.loads((folder / "trans.json").read_text())
        info = trans["trans_info"]
        frames = {}
        for ref in ds.frames(split):
            if ref.scene == scene:
                f = ds.load(ref)
                frames.setdefault(f.state, []).append(f)
        k = next(k for k in sorted(frames) if k + 1 in frames and any(
            p.instance == int(inst) and abs(frames[k + 1][0].part_by_id(p.id).joint.state - p.joint.state) > 1e-9
            and p.joint.type != "fixed" for p in frames[k][0].parts))
        for state, name in ((k, "start"), (k + 1, "end")):
            cams = json.loads((folder / name / "camera_train.json").read_text())
            focal = cams.pop("K")[0][0]
            for view, f in zip(sorted(cams), frames[state]):
                img = np.asarray(Image.open(folder / name / "train" / f"{view}.png"))
                H, W = img.shape[:2]
                assert (img[..., 3] > 0).tolist() == (f.instance == int(inst)).tolist()
                c2w = np.asarray(cams[view])[:3, :4]
                v, u = np.nonzero(f.instance == int(inst))
                dirs = np.stack([(u + 0.5 - W / 2) / focal, -(v + 0.5 - H / 2) / focal, -np.ones(len(u))], -1)
                hit = c2w[:, 3] + f.depth[v, u][:, None] * (dirs @ c2w[:, :3].T)
                pts, _ = f.lift(mask=f.instance == int(inst))
                assert len(pts) == 0 or np.abs(hit - _z_up(f, pts)).max() < 1e-4  # an instance out of this view
        start, end = frames[k][0], frames[k + 1][0]
        part = next(p for p in start.parts if p.instance == int(inst) and p.raw["index"] == trans["input"]["joint_id"])
        kind = info["type"]
        delta = info[kind]["r"] - info[kind]["l"]
        d, o = np.asarray(info["axis"]["d"]), np.asarray(info["axis"]["o"])
        # points of the part's body (its box's corners at a third of the way, start frame's camera frame)
        body = np.asarray(part.box.center) + np.asarray(part.box.rotation) * 0.3
        x = _z_up(start, body)
        moved = (x - o) @ axis_angle(d, np.radians(delta)).T + o if kind == "rotate" else x + d * delta
        # the same body points at the end state, carried by the end frame's box of the part
        e = end.part_by_id(part.id).box
        local = (body - np.asarray(part.box.center)) @ np.asarray(part.box.rotation)
        want = _z_up(end, local @ np.asarray(e.rotation).T + np.asarray(e.center))
        assert np.abs(moved - want).max() < 1e-5


def _z_up(frame, cam_points):
    """Camera-frame points of a frame in PARIS's z-up world."""
    from datagen.geometry import BLENDER_FROM_WORLD

    T = BLENDER_FROM_WORLD @ frame.world_from_camera
    return cam_points @ T[:3, :3].T + T[:3, 3]


def test_an_export_of_a_dataset_without_states_is_one_line(tiny_dataset, tmp_path):
    for fmt in ("ditto", "paris"):
        r = _export(fmt, tiny_dataset, tmp_path / fmt)
        assert r.returncode == 2 and r.stderr.strip().splitlines() == [
            f"error: {tiny_dataset}: no scene with several joint states (generate it with states=K, K > 1)"], r.stderr
        assert not (tmp_path / fmt).exists()
