"""benchmarks/learning.py's arithmetic on constructed training logs: wall time from the logged
step rates, the smoothed loss, the first row at the target."""
import json

from benchmarks.learning import curve, final_loss, smoothed, time_to


def _log(tmp_path, rows):
    path = tmp_path / "log.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_wall_time_adds_each_rows_steps_at_its_rate(tmp_path):
    log = _log(tmp_path, [{"step": 10, "steps_per_s": 2.0, "total": 9.0},
                          {"step": 20, "steps_per_s": 1.0, "total": 7.0},
                          {"step": 25, "steps_per_s": 5.0, "total": 6.0}])
    assert curve(log) == [(10, 5.0, 9.0), (20, 15.0, 7.0), (25, 16.0, 6.0)]


def test_the_target_is_met_by_the_smoothed_loss_not_one_lucky_row():
    pts = [(10, 1.0, 10.0), (20, 2.0, 4.0), (30, 3.0, 8.0), (40, 4.0, 5.0), (50, 5.0, 5.0)]
    assert time_to(pts, 5.0) == (20, 2.0)  # a single row dips under
    s = smoothed(pts, 2)
    assert [round(p[2], 3) for p in s] == [10.0, 7.0, 6.0, 6.5, 5.0]
    assert time_to(s, 5.0) == (50, 5.0)
    assert time_to(s, 4.0) is None


def test_the_loss_compared_is_the_last_decoder_layers_whatever_the_depth():
    deep = {"total": 10.0, "layer0/rotation": 3.0, "layer0/category": 2.0, "layer1/rotation": 1.0,
            "layer1/category": 4.0, "rotation": 4.0, "category": 6.0, "steps_per_s": 1.0}
    assert final_loss(deep) == 5.0
    assert final_loss({"total": 7.5, "steps_per_s": 1.0}) == 7.5  # a log without per-layer terms
