"""Configs: validated on load, one-line errors naming key, value and what is allowed."""
import json
import re
import subprocess
import sys

import pytest

from datagen.config import ConfigError, load_config

from conftest import REPO


@pytest.mark.parametrize("name", ["default.yaml", "paper.yaml", "test.yaml", "fitness.yaml"])
def test_shipped_configs_load_with_the_papers_field_of_view(name):
    cfg = load_config(REPO / "configs" / name)
    assert cfg.camera.hfov_deg == pytest.approx(86.64)


@pytest.mark.parametrize("name", ["cpu-tiny.yaml", "cpu-small.yaml", "gpu.yaml", "paper.yaml"])
def test_shipped_model_configs_load(name):
    from refmodel.config import load_ref_config

    cfg = load_ref_config(REPO / "configs" / "model" / name)
    assert cfg.name == name.removesuffix(".yaml") and cfg.data.mask == "predicted"


def test_a_model_config_refuses_more_points_than_a_frame_could_give():
    from refmodel.config import ConfigError as RefConfigError
    from refmodel.config import load_ref_config

    with pytest.raises(RefConfigError) as e:  # 10^8 lifted points ran for minutes before the first step
        load_ref_config(REPO / "configs" / "model" / "cpu-tiny.yaml", ["data.points=100000000"])
    assert str(e.value) == "config error: data.points = 100000000: Input should be less than or equal to 1048576"


def test_paper_config_has_the_papers_numbers():
    cfg = load_config(REPO / "configs" / "paper.yaml")
    assert (cfg.camera.width, cfg.camera.height, cfg.camera.hfov_deg) == (640, 360, 86.64)
    assert cfg.camera.per_scene == 10 and cfg.camera.min_distance == 0.5 and cfg.camera.sector_deg == 80
    assert cfg.scene.instances == (1, 4) and cfg.scene.gap == (0.1, 0.8) and cfg.scene.yaw_deg == 90
    assert cfg.visibility.max_occlusion == 0.5 and cfg.visibility.max_truncation == 0.25
    assert cfg.augment.revolute_max_deg == 135
    assert cfg.materials.room_pool == {"trainval": 353, "test": 85}
    assert cfg.lighting.pool == {"trainval": 113, "test": 29}
    assert cfg.shape.faces_per_instance == 10000 and cfg.shape.occupancy_points == 100000
    assert cfg.shape.surface_sigmas == (0.1, 0.01)
    assert cfg.assets.source == "partnet" and cfg.assets.test_fraction == 0.2


@pytest.mark.parametrize("override, key, allowed", [
    ("render.samplez=3", "render.samplez", "unknown key"),
    ("camera.width=abc", "camera.width", "valid integer"),
    ("camera.hfov_deg=200", "camera.hfov_deg", "less than 179"),
    ("scene.instances=[0,5]", "scene.instances", "1 <= min <= max <= 4"),
    ("assets.categories=[sofa]", "assets.categories", "allowed"),
    ("render.device=tpu", "render.device", "'auto', 'cpu' or 'gpu'"),
    ("seed=-1", "seed", "greater than or equal to 0"),
    ("scene.gap=[0.8,0.1]", "scene.gap", "min <= max"),
    # each of these failed every scene of a split at generation (a pool of none, a range reversed), or in a
    # traceback (a 1 x 1 HDR map divided by zero), where it now stops the config
    ("lighting.pool.test=0", "lighting.pool", "at least 1"),
    ("materials.room_pool.test=-2", "materials.room_pool", "at least 1"),
    ("lighting.pool.val=2", "lighting.pool", "unknown splits ['val']"),
    ("materials.randomize_splits=[train]", "materials.randomize_splits", "unknown splits ['train']"),
    ("materials.per_instance=[3,1]", "materials.per_instance", "1 <= min <= max"),
    ("lighting.resolution=[1,1]", "lighting.resolution", "at least 4 pixels"),
    ("shape.surface_sigmas=[-0.1,0.01]", "shape.surface_sigmas", "above 0"),
])
def test_bad_values_give_one_line_naming_key_value_and_allowed(override, key, allowed):
    with pytest.raises(ConfigError) as e:
        load_config(REPO / "configs" / "default.yaml", [override])
    msg = str(e.value)
    assert "\n" not in msg
    assert key in msg and allowed in msg
    value = override.split("=", 1)[1]
    assert value.strip("[]").split(",")[0] in msg


def test_a_check_across_sections_is_its_own_line_not_the_whole_config():
    with pytest.raises(ConfigError) as e:  # it printed "<root> = {...every key of the config...}: ..."
        load_config(REPO / "configs" / "default.yaml", ["lighting.pool={trainval: 3}"])
    assert str(e.value) == "config error: lighting.pool has no entry for split 'test'"


def test_overrides_are_typed():
    cfg = load_config(REPO / "configs" / "default.yaml", ["render.samples=3", "render.denoise=false",
                                                          "camera.distance=[1.5, 2.5]"])
    assert cfg.render.samples == 3 and cfg.render.denoise is False and cfg.camera.distance == (1.5, 2.5)


def test_a_dataset_records_silent_keys_only_where_they_are_set():
    """SILENT_DEFAULTS (dotted, ``*`` a split): left out at their default, kept where set, at any depth."""
    plain = load_config().to_json()
    assert "states" not in plain and "sensor" not in plain
    assert all("cameras" not in s for s in plain["splits"].values())
    given = load_config(REPO / "configs" / "test.yaml", ["states=2", "splits.test.cameras=3"]).to_json()
    assert given["states"] == 2 and given["splits"]["test"]["cameras"] == 3
    assert "cameras" not in given["splits"]["trainval"]


@pytest.mark.parametrize("package", ["datagen", "refmodel"])
def test_missing_file_and_bad_yaml(package, tmp_path):
    """Both packages' config files: a file that cannot be used is one line naming it."""
    from refmodel.config import ConfigError as RefConfigError
    from refmodel.config import load_ref_config

    load, error = {"datagen": (load_config, ConfigError), "refmodel": (load_ref_config, RefConfigError)}[package]
    with pytest.raises(error, match="does not exist"):
        load(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("seed: [1, 2\n")
    with pytest.raises(error, match="not valid YAML"):
        load(bad)
    latin = tmp_path / "latin.yaml"
    latin.write_bytes("name: caf\u00e9\n".encode("latin-1"))
    with pytest.raises(error, match="latin.yaml: not UTF-8 text"):
        load(latin)
    with pytest.raises(error, match="cannot be read"):
        load(tmp_path)
    listed = tmp_path / "list.yaml"
    listed.write_text("- seed\n")
    with pytest.raises(error, match="list.yaml: top level must be a mapping"):
        load(listed)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert load(empty).seed == 0
    # the overrides, read by one function for both packages (datagen.settings)
    with pytest.raises(error, match="'seed' is not of the form key.sub=value"):
        load(empty, ["seed"])
    with pytest.raises(error, match="'seed.x': 'seed' is not a section"):
        load(empty, ["seed=1", "seed.x=1"])
    section, key, value = {"datagen": ("render", "samples", 3), "refmodel": ("train", "max_steps", 7)}[package]
    nulled = tmp_path / "nulled.yaml"
    nulled.write_text(f"{section}:\n")  # a null section an override fills
    assert getattr(getattr(load(nulled, [f"{section}.{key}={value}"]), section), key) == value


def test_cli_config_error_exits_2_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "datagen", "generate", "--config", str(REPO / "configs" / "test.yaml"),
                        "--out", str(out), "camera.per_scene=11"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2
    assert "camera.per_scene = 11" in r.stderr and "less than or equal to 10" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("case", ["hdr_dir a file", "partnet_dir a file", "partnet_dir empty", "partnet_dir broken",
                                  "cache_dir a file"])
def test_a_source_folder_that_cannot_be_used_is_one_line(tmp_path, case):
    """A file given for a folder was a NotADirectoryError traceback (hdr_dir, cache_dir); a PartNet folder with
    no usable model skipped every scene and exited 0 with an empty dataset."""
    file, empty, broken = tmp_path / "f.txt", tmp_path / "empty", tmp_path / "broken"
    file.write_text("x")
    empty.mkdir()
    (broken / "7").mkdir(parents=True)
    (broken / "7" / "mobility.urdf").write_text("<robot")
    (broken / "7" / "meta.json").write_text('{"model_cat": "Box"}')
    overrides, says = {
        "hdr_dir a file": ([f"lighting.hdr_dir={file}"], f"error: lighting.hdr_dir '{file}' is not a folder"),
        "partnet_dir a file": ([f"assets.partnet_dir={file}"], f"asset error: {file}: not a folder"),
        "partnet_dir empty": ([f"assets.partnet_dir={empty}"], f"asset error: {empty}: no usable PartNet-Mobility "
                                                              "model (a model is a folder <id>/ with mobility.urdf"),
        "cache_dir a file": ([f"cache_dir={file}"], f"config error: cache_dir '{file}' is not a folder"),
        "partnet_dir broken": ([f"assets.partnet_dir={broken}"], f"asset error: {broken}: no usable PartNet-Mobility "
                                                                f"model (1 skipped, the first: {broken / '7' / 'mobility.urdf'}: "
                                                                "malformed URDF"),
    }[case]
    if "partnet" in case:
        overrides.append("assets.source=partnet")
    r = subprocess.run([sys.executable, "-m", "datagen", "generate", "--config", str(REPO / "configs" / "test.yaml"),
                        "--out", str(tmp_path / "out"), "--no-progress", *overrides], capture_output=True, text=True,
                       cwd=REPO)
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith(says), r.stderr[-2000:]
    assert not list((tmp_path / "out").glob("*/*/scene.json"))


@pytest.mark.parametrize("content, message", [
    (b'{"format": "caf\xe9"}', "not UTF-8 text"),
    (b'{"format": "datagen-manifest', "not valid JSON (line 1 column"),
    (b"[]", "expected a JSON object"),
])
def test_a_damaged_asset_manifest_is_one_line_naming_it(tmp_path, content, message):
    from datagen.assets.manifest import FORMAT, Manifest
    from datagen.assets.model import AssetError

    f = tmp_path / "manifest.json"
    f.write_bytes(content)
    with pytest.raises(AssetError, match=re.escape(f"{f}: cannot read manifest ({message}")):
        Manifest.read(f)
    f.write_text(json.dumps({"format": FORMAT, "root": "."}))
    with pytest.raises(AssetError, match=re.escape(f"{f}: field 'source' is missing")):
        Manifest.read(f)
