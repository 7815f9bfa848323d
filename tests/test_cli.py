"""The `datagen` command's subcommands, run as a user runs them."""
import json
import subprocess
import sys

import pytest

from conftest import FIXTURES, REPO, needs_fixtures

pytestmark = pytest.mark.heavy


def run(*args, cache):
    r = subprocess.run([sys.executable, "-m", "datagen", *args], capture_output=True, text=True, cwd=REPO,
                       env={**__import__("os").environ, "DATAGEN_CACHE": str(cache)})
    return r


def test_help_lists_the_subcommands():
    r = subprocess.run([sys.executable, "-m", "datagen", "--help"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0
    for cmd in ("generate", "validate", "assets", "debug-scene", "stats"):
        assert cmd in r.stdout


@pytest.mark.parametrize("argv, says", [
    (("datagen", "generate", "--out", "o", "--scenes", "-1"), "argument --scenes: '-1': expected an integer of at least 0"),
    (("datagen", "generate", "--out", "o", "--workers", "0"), "argument --workers: '0': expected an integer of at least 1"),
    (("datagen", "assets", "build-shapes", "--limit", "-1"), "argument --limit: '-1': expected an integer of at least 1"),
    (("datagen", "assets", "index", "--partnet-dir", "p", "--out", "o", "--test-fraction", "2"),
     "argument --test-fraction: '2': expected a number in [0, 1]"),
    (("refmodel", "eval", "--data", "d", "--pred", "p", "--out", "o", "--frames", "-1"),
     "argument --frames: '-1': expected an integer of at least 1")])
def test_a_count_out_of_range_is_a_usage_error(argv, says):
    """--scenes -1 ended in pydantic's traceback; --limit -1 and --frames -1 sliced off the last
    item; --workers 0 fell back to the config's: each is now argparse's usage error, exit 2."""
    r = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].endswith(f"error: {says}"), r.stderr[-2000:]


def test_a_file_where_a_folder_must_be_is_one_line(tmp_path, tiny_dataset):
    """An --out under a file was a NotADirectoryError traceback (generate, stats, refmodel train);
    index's --textures/--hdris failed only after every model was indexed."""
    f = tmp_path / "f"
    f.write_text("x")
    for argv, says in (
            (("datagen", "generate", "--config", REPO / "configs" / "test.yaml", "--out", f / "o", "--no-progress"),
             f"error: {f / 'o'}: a file is where a folder must be"),
            (("datagen", "stats", tiny_dataset, "--out", f / "r"), f"error: {f / 'r'}: a file is where a folder must be"),
            (("datagen", "assets", "index", "--partnet-dir", tmp_path, "--out", tmp_path / "i.json", "--hdris", f),
             f"error: --hdris {f}: not a folder"),
            (("refmodel", "train", "--config", REPO / "configs" / "model" / "cpu-tiny.yaml", "--data", tiny_dataset,
              "--out", f / "t", "--no-progress"), f"error: {f / 't'}: a file is where a folder must be")):
        r = subprocess.run([sys.executable, "-m", *map(str, argv)], capture_output=True, text=True, cwd=REPO)
        assert r.returncode == 2 and r.stderr.strip().splitlines() == [says], (argv, r.stderr[-2000:])


def test_a_folder_or_a_format_the_writer_lacks_where_a_file_must_be_is_one_line_before_the_work(tmp_path):
    """index's --out a folder failed after every model was indexed ('.x.tmp1234: Is a directory'), and
    preview's after every model was rendered (PIL's traceback, 'unknown file extension')."""
    folder = tmp_path / "d"
    folder.mkdir()
    manifest = REPO / "assets_manifest" / "fixtures.json"
    for argv, says in (
            (("assets", "index", "--partnet-dir", tmp_path, "--out", folder),
             f"error: --out {folder}: a folder; give the file's name (my-index.json)"),
            (("assets", "preview", "--manifest", manifest, "--out", folder),
             f"error: --out {folder}: a folder; give the file's name (fronts.png)"),
            (("assets", "preview", "--manifest", manifest, "--out", tmp_path / "sheet.xyz"),
             f"error: --out {tmp_path / 'sheet.xyz'}: expected a .png or .jpg or .jpeg file (fronts.png)")):
        r = subprocess.run([sys.executable, "-m", "datagen", *map(str, argv)], capture_output=True, text=True, cwd=REPO)
        assert r.returncode == 2 and r.stderr.strip().splitlines() == [says], (argv, r.stderr[-2000:])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"] and not list(folder.iterdir())


def test_generate_into_a_folder_of_other_files_refuses_and_writes_nothing(tmp_path):
    """It wrote its scenes beside whatever the folder held."""
    out = tmp_path / "papers"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    r = subprocess.run([sys.executable, "-m", "datagen", "generate", "--config", str(REPO / "configs" / "test.yaml"),
                        "--out", str(out), "--no-progress"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: {out} is not a dataset and holds other files (notes.txt); choose an empty or new --out"], r.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_generate_without_a_config_reads_the_default_from_any_folder(tmp_path, cache_dir):
    """The default --config was configs/default.yaml of the working directory: anywhere but the
    repository's root, a plain ``datagen generate --out o`` failed with 'does not exist'."""
    r = subprocess.run([sys.executable, "-m", "datagen", "generate", "--out", "o", "--scenes", "0", "--no-progress"],
                       capture_output=True, text=True, cwd=tmp_path, env={**__import__("os").environ,
                                                                          "DATAGEN_CACHE": str(cache_dir)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((tmp_path / "o" / "dataset.json").read_text())["config"]["name"] == "default"


def test_a_split_of_its_own_camera_count(tmp_path, cache_dir, tiny_dataset):
    """README: ``splits.test.cameras``: the test scene gets its own count, the frame the first camera's."""
    out = tmp_path / "wide"
    r = run("generate", "--config", "configs/test.yaml", "--out", str(out), "--no-progress", "splits.trainval.scenes=0",
            "splits.test.scenes=1", "splits.test.cameras=1", f"cache_dir={cache_dir}", cache=cache_dir)
    assert r.returncode == 0, r.stderr[-2000:]
    assert sorted(p.name for p in (out / "test" / "000000").iterdir() if p.is_dir()) == ["00"]
    assert json.loads((out / "dataset.json").read_text())["config"]["splits"]["test"]["cameras"] == 1
    for name in ("rgb.png", "depth.exr", "part.png"):  # the default dataset's first test camera
        assert (out / "test/000000/00" / name).read_bytes() == (tiny_dataset / "test/000000/00" / name).read_bytes()


def test_build_procedural_and_shapes(tmp_path, cache_dir):
    r = run("assets", "build-procedural", "--count", "2", "--out", str(tmp_path / "lib"), cache=cache_dir)
    assert r.returncode == 0, r.stderr
    man = json.loads((tmp_path / "lib" / "manifest.json").read_text())
    assert len(man["models"]) == 20 and {m["category"] for m in man["models"]} == {
        "dishwasher", "trashcan", "safe", "oven", "storage", "table", "microwave", "refrigerator", "washing_machine", "box"}
    r = run("assets", "build-shapes", "--config", "configs/test.yaml", "--limit", "2", "assets.source=manifest",
            f"assets.manifest={tmp_path / 'lib' / 'manifest.json'}", f"cache_dir={cache_dir}", cache=cache_dir)
    assert r.returncode == 0, r.stderr
    assert "shapes for 2 assets" in r.stdout


@needs_fixtures
def test_index_a_partnet_folder(tmp_path, cache_dir):
    r = run("assets", "index", "--partnet-dir", str(FIXTURES), "--out", str(tmp_path / "pm.json"), cache=cache_dir)
    assert r.returncode == 0, r.stderr
    man = json.loads((tmp_path / "pm.json").read_text())
    assert len(man["models"]) == 9 and not man["skipped"]
    committed = json.loads((REPO / "assets_manifest" / "fixtures.json").read_text())
    assert {(m["id"], m["checksum"], m["split"]) for m in man["models"]} == {
        (m["id"], m["checksum"], m["split"]) for m in committed["models"]}


@needs_fixtures
def test_indexing_a_folder_one_level_off_is_one_line_and_writes_nothing(tmp_path, cache_dir):
    """The fixtures' parent (or one model's folder) was indexed as an empty manifest, exit 0, where
    generate with the same folder refused it."""
    for root in (FIXTURES.parent, sorted(FIXTURES.iterdir())[0]):
        r = run("assets", "index", "--partnet-dir", str(root), "--out", str(tmp_path / "pm.json"), cache=cache_dir)
        assert r.returncode == 2 and r.stderr.strip().splitlines()[-1] == (
            f"asset error: {root}: no usable PartNet-Mobility model (a model is a folder <id>/ with mobility.urdf "
            "and meta.json)"), r.stderr[-2000:]
        assert not (tmp_path / "pm.json").exists()


def test_debug_scene_fresh_and_stats(tmp_path, cache_dir, tiny_dataset):
    r = run("debug-scene", "--config", "configs/test.yaml", "--split", "test", "--index", "0", "--out",
            str(tmp_path / "dbg"), f"cache_dir={cache_dir}", cache=cache_dir)
    assert r.returncode == 0, r.stderr
    assert len(list((tmp_path / "dbg").glob("test-000000-*.png"))) == 2
    assert (tmp_path / "dbg" / "test-000000.glb").exists()
    r = run("stats", str(tiny_dataset), "--out", str(tmp_path / "rep"), cache=cache_dir)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "rep" / "report.html").exists() and (tmp_path / "rep" / "stats.json").exists()


def test_a_broken_scene_json_is_one_line_in_debug_scene_and_a_failure_in_validate(tiny_dataset, tmp_path, cache_dir):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    scene = sorted((data / "test").glob("*/scene.json"))[0]
    d = json.loads(scene.read_text())
    del d["instances"][0]["parts"]
    scene.write_text(json.dumps(d))
    r = run("debug-scene", str(scene.parent), "--out", str(tmp_path / "dbg"), cache=cache_dir)
    assert r.returncode == 2 and r.stderr.strip() == f"error: {scene}: field 'parts' is missing"
    r = run("validate", str(data), "--deep", "--no-progress", cache=cache_dir)
    assert r.returncode == 1 and "field 'parts' is missing" in r.stdout and "Traceback" not in r.stderr


def test_validate_exit_codes(tiny_dataset, tmp_path, cache_dir):
    assert run("validate", str(tiny_dataset), "--no-progress", cache=cache_dir).returncode == 0
    (tmp_path / "empty").mkdir()
    r = run("validate", str(tmp_path / "empty"), "--no-progress", cache=cache_dir)
    assert r.returncode == 1 and "dataset.json is missing" in r.stdout
    r = run("validate", str(tmp_path / "mistyped"), "--no-progress", cache=cache_dir)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [f"error: {tmp_path / 'mistyped'}: no such folder"]
