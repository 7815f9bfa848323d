"""The per-frame maps (config ``maps``, all three by default): written by real renders, read
through ``datagen.io``, proven by ``validate --deep``'s other routes, each check able to fail; a
dataset without them (``maps=[]``, or one recorded before the key) is the same but for their files."""
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import FIXTURES, REPO, needs_fixtures
from datagen.validate.maps import NPCS_RIM

pytestmark = pytest.mark.heavy

NONE = ["maps=[]"]


def _generate(out, cache_dir, *over):
    from datagen.config import load_config
    from datagen.pipeline import RunOptions, generate

    cfg = load_config(REPO / "configs" / "test.yaml", [f"cache_dir={cache_dir}", *over])
    generate(cfg, out, RunOptions(progress=False))
    return out


@pytest.fixture(scope="module")
def mapped(tiny_dataset):
    return tiny_dataset  # configs/test.yaml leaves maps at its default, all three


@pytest.fixture(scope="module")
def plain(tmp_path_factory, cache_dir):
    return _generate(tmp_path_factory.mktemp("plain") / "ds", cache_dir, *NONE)


def test_maps_are_written_read_and_pass_the_deep_checks(mapped, plain):
    from datagen.io import Dataset, FrameError
    from datagen.validate.checks import validate

    rep = validate(mapped, deep=True)
    assert rep.ok, rep.errors[:5]
    # every pixel's depth-map normal against the pass, edges included: a small share is off (silhouettes)
    normals = [c.normals for c in rep.deep]
    assert all(n is not None and n.pixels > 0 for n in normals)
    share = sum(n.off for n in normals) / sum(n.pixels for n in normals)
    assert 0 < share < 0.05 and f"{share:.2%} of" in rep.summary(), rep.summary()
    ds = Dataset(mapped)
    for ref in ds.frames():
        f = ds.load(ref)
        obj, hit = f.part > 0, f.depth > 0
        n, npcs, naocs = f.map("normal"), f.map("npcs"), f.map("naocs")
        length = np.linalg.norm(n[hit], axis=-1)
        assert ref.path.joinpath("normal.exr").is_file() and np.allclose(length[length > 0], 1, atol=2e-3) and (length == 0).mean() < 0.005 and not n[~hit].any()
        assert (np.abs(npcs[obj]) <= 0.5 + NPCS_RIM).all() and not npcs[~obj].any()
        assert (np.abs(naocs[obj]) <= 0.5 + NPCS_RIM).all() and not naocs[~obj].any()  # inside the unit-diagonal box
        # the same frames as without maps: a map adds files, it changes none
        same = plain / ref.split / ref.scene / ref.frame
        for name in ("rgb.png", "depth.exr", "part.png", "frame.json"):
            assert (same / name).read_bytes() == (ref.path / name).read_bytes(), name
        assert not any((same / f"{m}.exr").exists() for m in ("normal", "npcs", "naocs"))
    with pytest.raises(FrameError, match="generated without maps"):
        Dataset(plain).load(Dataset(plain).frames()[0]).map("npcs")


@pytest.mark.parametrize("name, corrupt, says", [
    ("normal", lambda m: -m, "normal.exr differs from the depth map's normals"),
    ("normal", lambda m: m * 0.5, "not unit length"),
    ("npcs", lambda m: np.where(m != 0, m + 0.02, 0), "npcs.exr differs from the depth carried by the labels"),
    ("npcs", lambda m: np.where(m != 0, m * 1.2, 0), "lie outside [-0.5, 0.5]^3"),
    ("naocs", lambda m: m[..., [2, 1, 0]], "naocs.exr differs from the depth carried by the labels")])
def test_each_map_check_catches_a_wrong_map(mapped, tmp_path, name, corrupt, says):
    from datagen.fileio import read_map_exr, write_map_exr
    from datagen.validate.checks import validate

    bad = tmp_path / "bad"
    shutil.copytree(mapped, bad)
    frame = sorted(bad.glob(f"trainval/*/*/{name}.exr"))[0]
    write_map_exr(frame, corrupt(read_map_exr(frame)).astype(np.float32))
    rep = validate(bad, deep=True)
    assert not rep.ok and any(says in str(e) for e in rep.errors), [str(e) for e in rep.errors[:3]]
    if name == "normal" and "differs" in says:  # every turned normal is off
        n = next(c.normals for c in rep.deep if frame.parent.as_posix().endswith(c.frame))
        assert n.off > 0.9 * n.pixels


def test_a_dataset_recorded_before_the_maps_key_validates_and_resumes_as_made(plain, tmp_path):
    """Maps became a default after datasets were written without the key: absent, it reads as []."""
    from datagen.record import recorded_config
    from datagen.validate.checks import validate

    old = tmp_path / "old"
    shutil.copytree(plain, old)
    meta = json.loads((old / "dataset.json").read_text())
    del meta["config"]["maps"]
    (old / "dataset.json").write_text(json.dumps(meta))
    assert recorded_config(old)["maps"] == []
    rep = validate(old, deep=False)
    assert rep.ok, rep.errors[:3]
    r = subprocess.run([sys.executable, "-m", "datagen", "generate", "--out", str(old), "--resume", "--no-progress"],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    assert not [f for f in old.glob("*/*/*/*.exr") if f.stem in ("normal", "npcs", "naocs")]


def test_an_unknown_map_is_one_line_and_nothing_written(tmp_path):
    r = subprocess.run([sys.executable, "-m", "datagen", "generate", "--config", str(REPO / "configs" / "test.yaml"),
                        "--out", str(tmp_path / "o"), "--no-progress", "maps=[normal,curvature]"],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "config error: maps.1 = \"curvature\": Input should be 'normal', 'npcs' or 'naocs'"], r.stderr[-2000:]
    assert not (tmp_path / "o").exists()


@needs_fixtures
def test_maps_of_real_models_resized_anisotropically_pass_the_deep_checks(tmp_path, cache_dir):
    from datagen.validate.checks import validate

    out = _generate(tmp_path / "real", cache_dir, "assets.source=partnet", f"assets.partnet_dir={FIXTURES}",
                    "splits.trainval.scenes=2", "splits.test.scenes=1")
    from datagen.roots import Roots

    rep = validate(out, deep=True, roots=Roots.from_env(partnet=FIXTURES))
    assert rep.ok, rep.errors[:5]
    frames = json.loads((out / "dataset.json").read_text())["splits"]
    assert sum(v["frames"] for v in frames.values()) >= 3
