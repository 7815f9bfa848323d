"""Exports of a dataset for other people's trainers: COCO masks (coco.py) and OPD's layout (opd.py)."""
