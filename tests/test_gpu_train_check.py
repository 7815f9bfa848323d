"""scripts/gpu_train_check.sh at tiny size on the CPU, so the one-GPU check cannot break unseen."""
import json
import os
import subprocess

import pytest

from conftest import REPO

pytestmark = pytest.mark.heavy


def test_every_stage_runs_and_writes_its_line_and_file(tiny_dataset, tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "OUT": str(out), "DEVICE": "cpu", "TINY": "1", "DATA": str(tiny_dataset),
           "PY": str(REPO / ".venv" / "bin" / "python")}
    r = subprocess.run(["bash", str(REPO / "scripts" / "gpu_train_check.sh")], cwd=REPO, capture_output=True, text=True,
                       env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = (out / "summary.txt").read_text().splitlines()
    assert [x.split(":")[0] for x in lines] == [f"[train-check] {s}" for s in ("device", "speed", "loss", "project")]
    assert all(": exit 0," in x for x in lines), lines
    assert sorted(p.name for p in out.iterdir()) == ["device.json", "log.txt", "loss.json", "project.json",
                                                     "speed.json", "summary.txt"]  # within a lent machine's 8 files
    speed = json.loads((out / "speed.json").read_text())["rows"]
    assert speed and speed[0]["seconds_per_step"] > 0
    proj = json.loads((out / "project.json").read_text())
    assert proj["hours_1_gpu_batch26x2"] > 0 and proj["hours_8_gpus"] == pytest.approx(proj["hours_1_gpu_batch26x2"] / 8)
    assert json.loads((out / "loss.json").read_text())["steps"] == 3
