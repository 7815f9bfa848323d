"""scripts/gpu_check.sh, the check for a GPU machine, runs every stage on the CPU at tiny size, so it
cannot break unseen before a GPU is at hand; a stage over its time limit is reported and the rest run."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
STAGES = ("device", "first", "second", "scale", "quality")

pytestmark = pytest.mark.heavy


def _check(out: Path, cache: Path, **env):
    (out.parent / "tmp").mkdir()
    env = {**os.environ, "OUT": str(out), "DEVICE": "cpu", "TINY": "1", "PY": sys.executable, "CACHE": str(cache),
           "TMPDIR": str(out.parent / "tmp"), **env}
    r = subprocess.run(["bash", "scripts/gpu_check.sh"], cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return (out / "summary.txt").read_text()


def test_every_stage_runs_on_the_cpu_at_tiny_size(cache_dir, tmp_path):
    summary = _check(tmp_path / "out", cache_dir)
    for stage in STAGES:
        assert f"[gpu-check] {stage}: exit 0," in summary, summary
    assert "[gpu-check] Cycles device: CPU" in summary
    assert summary.count("this run (local, 1 workers): 1 frames of 1 scenes") == 2, summary
    assert "[scale] local" in summary and "[quality] Pareto front" in summary, summary
    for name in ("log.txt", "scale.json", "quality.json", "quality.md"):
        assert (tmp_path / "out" / name).stat().st_size > 0, name
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(
        ["log.txt", "summary.txt", "scale.json", "quality.json", "quality.md"])  # what a lent machine sends back
    assert not list((tmp_path / "tmp").iterdir())  # the scratch datasets and every temp folder removed


def test_a_stage_over_its_limit_is_reported_and_the_rest_run(cache_dir, tmp_path):
    summary = _check(tmp_path / "out", cache_dir, LIMITS="120 1 300 1 300")
    assert "[gpu-check] first: exit 124 (time limit 1 s)" in summary, summary
    assert "[gpu-check] scale: exit 124 (time limit 1 s)" in summary, summary
    for stage in ("device", "second", "quality"):
        assert f"[gpu-check] {stage}: exit 0," in summary, summary
    assert not list((tmp_path / "tmp").iterdir())  # a stage stopped at its limit leaves nothing behind either
