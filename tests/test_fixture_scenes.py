"""Real models in generated scenes: every label passes validate --deep, on CAD that breaks toy models."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import FIXTURES, REPO, SHARED, needs_fixtures

pytestmark = [pytest.mark.heavy, needs_fixtures]


def test_modelled_open_fixture_passes_deep_check(tmp_path, cache_dir):
    """A door whose mesh is modelled open by a non-right angle, limits straddling 0, instances
    stretched anisotropically: its placement shears, and its frames must still pass."""
    from derived import modelled_open
    from datagen.report.stats import write_report

    pm = tmp_path / "pm"
    modelled_open(FIXTURES / "11178", pm / "11178", "link_0", 0.7)
    out = tmp_path / "ds"
    r = subprocess.run([sys.executable, "-m", "datagen", "generate", "--config", "configs/test.yaml", "--out", str(out),
                        "--no-progress", "--check", f"cache_dir={cache_dir}", "assets.source=partnet",
                        f"assets.partnet_dir={pm}", "assets.test_fraction=0.5", "camera.width=320", "camera.height=180",
                        "camera.per_scene=3", "scene.instances=[1,1]", "splits.trainval.scenes=2", "splits.test.scenes=0",
                        "augment.resize=range"],
                       cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert "6 of 6 frames of 2 scenes pass validate --deep" in r.stdout
    big = 0
    for scene in sorted((out / "trainval").iterdir()):
        check = json.loads((scene / "check.json").read_text())
        assert check["ok"] and len(check["frames"]) == 3
        for fid, f in check["frames"].items():
            assert f["part_agreement"] >= 0.995 and f["depth_median_mm"] < 1.0
            meta = json.loads((scene / fid / "frame.json").read_text())
            big += sum(p["pixels"] >= 1000 for p in meta["parts"] if not p["ignored"])
        spec = json.loads((scene / "scene.json").read_text())
        assert any(np.abs(np.diff(spec["instances"][0]["scale"])).max() > 0.05 for _ in [0])  # anisotropic
    assert big >= 6  # the door and the body are large in most frames: the in-box check is meaningful
    write_report(out, tmp_path / "report")
    stats = json.loads((tmp_path / "report" / "stats.json").read_text())
    assert stats["deep_check"] == {"frames_checked": 6, "frames_failed": []}
    bad = json.loads((out / "trainval" / "000000" / "check.json").read_text())
    bad["frames"]["01"]["ok"] = False
    (out / "trainval" / "000000" / "check.json").write_text(json.dumps(bad))
    write_report(out, tmp_path / "report2")
    stats = json.loads((tmp_path / "report2" / "stats.json").read_text())
    assert stats["deep_check"]["frames_failed"] == ["trainval/000000/01"]


@pytest.mark.skipif(not (SHARED / "fixtures" / "partnet_mobility_more").is_dir(),
                    reason="../shared/fixtures/partnet_mobility_more is absent")
def test_every_fixture_passes_deep_validation(tmp_path, cache_dir, capsys):
    """scripts/check_fixtures.py at tiny size: all twenty real models lead a scene, deep checks pass."""
    sys.path.insert(0, str(REPO / "scripts"))
    import check_fixtures

    rc = check_fixtures.main(["--out", str(tmp_path), "--frames", "1", "--size", "256x144", "--no-progress",
                              f"cache_dir={cache_dir}", "shape.alpha=10", "shape.offset=1", "render.samples=1",
                              "render.denoise=false"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "20 models;" in text and "models in no frame" not in text


@pytest.mark.parametrize("args, says", [(["--size", "320"], "--size '320': expected WxH, e.g. 320x180"),
                                        (["--frames", "0"], "config error: camera.per_scene = 0")])
def test_check_fixtures_bad_arguments_are_one_line(tmp_path, args, says):
    """A traceback before: ValueError from unpacking --size, ConfigError from --frames 0."""
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "check_fixtures.py"), "--out", str(tmp_path), *args],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode in (1, 2) and says in r.stderr.strip().splitlines()[-1] and "Traceback" not in r.stderr, r.stderr
