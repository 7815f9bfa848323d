"""``python -m benchmarks [section ...]``: the generator's sections (scene, render, memory,
shapes; benchmarks/generator.py), ``model ...`` for the reference model's step (benchmarks/model.py),
``learning ...`` for its wall time to a training loss under two settings (benchmarks/learning.py),
``maps ...`` for what the per-frame maps cost a frame (benchmarks/maps.py), ``states ...`` for what
later joint states cost a scene (benchmarks/states.py), ``sensor ...`` for what the stereo sensor's
depth costs a frame (benchmarks/sensor.py), ``unions ...`` for the memory a mesh union keeps
(benchmarks/unions.py), ``boxes ...`` for where a trained detector's boxes fail (benchmarks/boxes.py),
``probe ...`` for what its features know of a part's yaw and category (benchmarks/probe.py),
``naming ...`` for whether a dataset's categories can be learnt to transfer at all (benchmarks/naming.py)."""
import importlib
import signal
import sys

from datagen.stopping import Stopped  # the stop signal datagen's generate raises inside a section

from . import COMMANDS


def run() -> int:
    if sys.argv[1:2] and sys.argv[1] in COMMANDS:
        return importlib.import_module(f"benchmarks.{sys.argv[1]}").main(sys.argv[2:])
    from .generator import main

    return main()


try:
    sys.exit(run())
except (KeyboardInterrupt, Stopped) as e:  # a measurement in the foreground keeps nothing that a rerun needs
    # Stopped: the signal came while datagen's generate ran inside the benchmark (it takes SIGTERM and SIGHUP too)
    signum = e.signum if isinstance(e, Stopped) else signal.SIGINT
    print(f"benchmarks: stopped by {signal.Signals(signum).name} before its figures; run it again", file=sys.stderr)
    sys.exit(128 + signum)
