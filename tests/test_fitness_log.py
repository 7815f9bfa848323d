"""The fitness report's training figures from a log.jsonl with a resume in it (scripts/fitness.py)."""
import sys

from conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
import fitness  # noqa: E402


def _row(step, rate, data_s=0.1):
    return {"step": step, "steps_per_s": rate, "data_s": data_s, "model_s": 1.0, "data_share": data_s / (1 + data_s)}


def test_a_resume_drops_the_rows_of_the_steps_it_redoes_and_the_pause_in_them():
    plain = [_row(s, 1.0) for s in range(10, 70, 10)]
    # stopped at 45 after a long pause (10 steps in 1,000 s), resumed from the checkpoint at 20
    resumed = [_row(10, 1.0), _row(20, 1.0), _row(30, 1.0), _row(40, 0.01, 9.0),
               _row(30, 1.0), _row(40, 1.0), _row(50, 1.0), _row(60, 1.0)]
    assert [r["step"] for r in fitness.kept_rows(resumed)] == [10, 20, 30, 40, 50, 60]
    assert fitness.train_seconds(resumed) == fitness.train_seconds(plain) == 60.0
    assert fitness.data_share(resumed) == fitness.data_share(plain)
