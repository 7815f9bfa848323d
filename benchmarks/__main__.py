"""``python -m benchmarks [section ...]``: the generator's sections (scene, render, memory,
shapes; benchmarks/generator.py), or ``model ...`` for the reference model (benchmarks/model.py)."""
import sys

if sys.argv[1:2] == ["model"]:
    from .model import main

    sys.exit(main(sys.argv[2:]))

from .generator import main

sys.exit(main())
