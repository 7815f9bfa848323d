"""The import rule of docs/ARCHITECTURE.md holds on the source (scripts/import_graph.py)."""
import sys

from conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
import import_graph  # noqa: E402


def test_imports_run_downhill_only():
    assert import_graph.violations() == []


def test_the_checker_catches_each_kind_of_violation(tmp_path):
    """A copy of the package with one bad import of each kind planted in it."""
    import shutil

    for pkg in ("datagen",):
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    plant = {
        "datagen/geometry.py": "from .pipeline import generate\n",  # upward
        "datagen/assets/model.py": "from ..pipeline import _Worker\n",  # private, across packages (and upward)
        "datagen/scene/spec.py": "import bpy\n",  # Blender outside the render stage
        "datagen/camera/sampling.py": "from ..visibility import raycast\n",  # sideways: equal ranks
    }
    for f, line in plant.items():
        p = tmp_path / f
        p.write_text(p.read_text() + "\n" + line)
    (tmp_path / "refmodel").mkdir()
    (tmp_path / "refmodel" / "__init__.py").write_text("from datagen.geometry import rigid\n")
    bad = "\n".join(import_graph.violations(tmp_path))
    assert "geometry (rank 0) imports pipeline" in bad
    assert "private ['_Worker']" in bad
    assert "bpy imported outside datagen/render" in bad
    assert "camera (rank 5) imports visibility (rank 5)" in bad
    assert "refmodel imports datagen.geometry" in bad
    assert "import cycle" in bad  # pipeline imports geometry, which now imports pipeline


import structure_rules  # noqa: E402


def test_functions_are_short_take_few_positional_arguments_and_the_box_table_is_defined_once():
    assert structure_rules.violations() == []


def test_the_shape_checker_catches_each_kind_of_violation(tmp_path):
    import shutil

    for pkg in ("datagen", "refmodel"):
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    long_body = "\n".join(f"    x{k} = {k}" for k in range(85))
    plant = {
        "datagen/geometry.py": f"def too_long():\n{long_body}\n    return 0\n"
                               "def too_many(a, b, c, d, e, f, g, h):\n    return a\n",
        "refmodel/kpf.py": "SIGNS2 = [[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)]\n"
                           "def my_corners(c, s):\n    return c + SIGNS * s\n",
    }
    for f, code in plant.items():
        p = tmp_path / f
        p.write_text(p.read_text() + "\n\n" + code)
    bad = "\n".join(structure_rules.violations(tmp_path))
    assert "too_long: 87 lines (more than 80)" in bad
    assert "too_many: 8 positional parameters" in bad
    assert "refmodel/kpf.py: a second definition of the box corner table" in bad
    assert "my_corners: box corners computed again" in bad
    assert structure_rules.violations() == []  # and the real tree has none


def test_eval_and_view_start_without_torch():
    """`refmodel eval` and `view` read predictions and frames only: torch (a second or two of every
    start, and RoMa's torch._dynamo another) is imported by the commands that run a model."""
    import subprocess

    code = ("import sys; import refmodel.cli, refmodel.evaluate, refmodel.view, refmodel.frames, refmodel.checkpoint; "
            "print(sorted({'torch', 'roma'} & set(sys.modules)))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "[]", (r.stdout, r.stderr[-2000:])
