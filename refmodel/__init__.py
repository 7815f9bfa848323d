"""The paper's reference model (NeurIPS 2023), the consumer of datagen's datasets.

It reads datasets only through ``datagen.io``; docs/REFMODEL.md describes it.
"""

__version__ = "0.1.0"
