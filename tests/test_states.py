"""Several joint states of a scene (config ``states``): real renders of every camera at each state,
the sampling rules of state 0 kept at every state, scene flow between them proven by
``validate --deep``'s other routes (each check able to fail), and states: 1 byte for byte as before."""
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import FIXTURES, REPO, needs_fixtures

pytestmark = pytest.mark.heavy


def _generate(out, cache_dir, *over):
    from datagen.config import load_config
    from datagen.pipeline import RunOptions, generate

    cfg = load_config(REPO / "configs" / "test.yaml", [f"cache_dir={cache_dir}", *over])
    generate(cfg, out, RunOptions(progress=False))
    return out


@pytest.fixture(scope="module")
def moving(tmp_path_factory, cache_dir):
    return _generate(tmp_path_factory.mktemp("states") / "ds", cache_dir, "states=3")


def _specs(root):
    from datagen.layout import SCENE_FILE, iter_scenes
    from datagen.roots import Roots
    from datagen.scene.spec import SceneSpec

    return [(sc, SceneSpec.read(sc / SCENE_FILE, Roots.from_env(root))) for _, sc in iter_scenes(root)]


def test_every_camera_is_rendered_at_every_state_and_passes_the_deep_checks(moving):
    from datagen.io import Dataset
    from datagen.validate.checks import validate

    rep = validate(moving, deep=True)
    assert rep.ok, [str(e) for e in rep.errors[:5]]
    for sc, spec in _specs(moving):
        assert len(spec.states) == 2
        names = sorted(d.name for d in sc.iterdir() if d.is_dir())
        assert names == sorted(f"{c.id}{s}" for c in spec.cameras for s in ("", "s1", "s2"))
        assert all((sc / f"{c.id}{s}" / "flow.exr").is_file() for c in spec.cameras for s in ("", "s1"))
        assert not any((sc / f"{c.id}s2" / "flow.exr").exists() for c in spec.cameras)  # the last state has no next
    ds = Dataset(moving)
    refs = ds.frames()
    assert sorted({ds.load(r).state for r in refs}) == [0, 1, 2]
    f = ds.load(next(r for r in refs if r.frame.endswith("s1")))
    scene, optical, visible = f.flow()
    assert scene.shape == f.depth.shape + (3,) and optical.shape == f.depth.shape + (2,) and visible.any()
    assert np.abs(scene[f.part == 0]).max() == 0  # the room does not move


def test_later_states_keep_the_rules_of_state_zero(moving):
    from datagen.articulation.instance import parts_collide
    from datagen.scene.placement import footprint, world_footprint
    from datagen.scene.states import MIN_CHANGE, scene_at_state

    for _, spec in _specs(moving):
        views = [scene_at_state(spec, k) for k in range(3)]
        for k in (1, 2):
            for a, b in zip(views[k - 1].instances, views[k].instances):
                moved = [pb for pa, pb in zip(a.parts, b.parts)
                         if pb.state_max > 0 and abs(pb.state - pa.state) >= MIN_CHANGE * pb.state_max - 1e-9]
                assert moved or all(p.state_max == 0 for p in b.parts), (spec.scene_id, k, b.model_id)
                assert all(0 <= p.state <= p.state_max + 1e-12 for p in b.parts)
                assert not parts_collide(b, 0.01 + 1e-6)
            prints = [world_footprint(footprint(i), i.yaw, i.position) for i in views[k].instances]
            assert all(not prints[i].intersects(prints[j]) for i in range(len(prints)) for j in range(i))


def test_one_state_is_byte_for_byte_the_dataset_of_before(tiny_dataset, tmp_path, cache_dir):
    one = _generate(tmp_path / "one", cache_dir, "states=1")
    files = sorted(p.relative_to(tiny_dataset) for p in tiny_dataset.rglob("*") if p.is_file() and "logs" not in p.parts)
    assert files == sorted(p.relative_to(one) for p in one.rglob("*") if p.is_file() and "logs" not in p.parts)
    differ = [str(f) for f in files if (tiny_dataset / f).read_bytes() != (one / f).read_bytes()
              and f.name != "dataset.json"]
    assert not differ, differ[:5]
    a, b = (json.loads((d / "dataset.json").read_text()) for d in (tiny_dataset, one))
    assert a["config"] == b["config"] and "states" not in a["config"] and a["config_hash"] == b["config_hash"]


def _corrupt_flow(frame, f):
    from datagen.fileio import read_exr, write_exr

    ch = read_exr(frame / "flow.exr")
    write_exr(frame / "flow.exr", f(ch))


@pytest.mark.parametrize("what, says", [
    ("scene_flow", "scene flow differs from the parts' box motions"),
    ("optical_flow", "optical flow is not the projection"),
    ("visible", "land"),
    ("transform", "transform to the next state carries its box"),
    ("next_depth", "land"),
])
def test_each_state_check_catches_a_wrong_label(moving, tmp_path, what, says):
    from datagen.fileio import read_png, write_png
    from datagen.validate.checks import validate

    bad = tmp_path / "bad"
    shutil.copytree(moving, bad)
    sc = bad / "trainval" / "000000"
    frame = sc / "00"
    if what == "scene_flow":
        _corrupt_flow(frame, lambda ch: {**ch, "X": np.where(ch["X"] != 0, ch["X"] * 1.1 + 0.002, 0)})
    elif what == "optical_flow":
        _corrupt_flow(frame, lambda ch: {**ch, "U": ch["U"] + 1.0})
    elif what == "visible":  # every pixel of every frame called visible: somewhere hidden ones do not land
        for f in bad.glob("*/*/*/flow_visible.png"):
            write_png(f, np.ones_like(read_png(f)))
    elif what == "transform":
        spec = json.loads((sc / "scene.json").read_text())
        T = spec["states"][0]["from_previous"]
        key = next(k for k in T)
        T[key][0][3] += 0.01
        (sc / "scene.json").write_text(json.dumps(spec))
    else:  # the next state's frame replaced by this one: its parts are not where the flow carries them
        for name in ("depth.exr", "part.png"):
            shutil.copy(frame / name, sc / "00s1" / name)
    rep = validate(bad, deep=True)
    assert not rep.ok and any(says in str(e) for e in rep.errors), [str(e) for e in rep.errors[:4]]


def test_a_state_count_out_of_range_is_one_line_and_nothing_written(tmp_path):
    for bad, says in (("0", "greater than or equal to 1"), ("-2", "greater than or equal to 1"),
                      ("17", "less than or equal to 16")):
        r = subprocess.run([sys.executable, "-m", "datagen", "generate", "--config", str(REPO / "configs" / "test.yaml"),
                            "--out", str(tmp_path / "o"), "--no-progress", f"states={bad}"],
                           capture_output=True, text=True, cwd=REPO)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and says in r.stderr, r.stderr[-800:]
        assert not (tmp_path / "o").exists()


@needs_fixtures
def test_states_of_real_models_resized_anisotropically_pass_the_deep_checks(tmp_path, cache_dir):
    from datagen.roots import Roots
    from datagen.validate.checks import validate

    out = _generate(tmp_path / "real", cache_dir, "states=2", "assets.source=partnet", f"assets.partnet_dir={FIXTURES}",
                    "splits.trainval.scenes=2", "splits.test.scenes=1")
    rep = validate(out, deep=True, roots=Roots.from_env(partnet=FIXTURES))
    assert rep.ok, [str(e) for e in rep.errors[:5]]
    assert any(d.name.endswith("s1") for d in out.rglob("*") if d.is_dir())


def test_the_reference_model_trains_and_evaluates_on_one_states_frames(moving, tmp_path):
    """Each frame of a state is a single RGBD frame: a list of one state's frames is all it takes."""
    lst = tmp_path / "state1.txt"
    lst.write_text("".join(f"{p.parent.parent.parent.name}/{p.parent.parent.name}/{p.parent.name}\n"
                           for p in sorted(moving.glob("*/*/*s1/frame.json"))))
    model = REPO / "configs" / "model" / "cpu-tiny.yaml"
    run = [sys.executable, "-m", "refmodel"]
    steps = [["train", "--config", model, "--data", moving, "--out", tmp_path / "t", "--no-progress",
              f"train.split={lst}", "train.max_steps=2"],
             ["predict", "--checkpoint", tmp_path / "t" / "checkpoint.pt", "--data", moving, "--split", lst,
              "--mask", "gt", "--out", tmp_path / "p", "--no-progress", "--frames", "2"],
             ["eval", "--data", moving, "--pred", tmp_path / "p", "--split", lst, "--out", tmp_path / "e", "--frames", "2"]]
    for argv in steps:
        r = subprocess.run([*run, *map(str, argv)], capture_output=True, text=True, cwd=REPO)
        assert r.returncode == 0, (argv[0], r.stderr[-2000:])
    assert json.loads((tmp_path / "e" / "metrics.json").read_text())["frames"] == 2
