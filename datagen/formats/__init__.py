"""Exports of a dataset for other people's trainers: COCO masks (coco.py), OPD's layout (opd.py),
Ditto's (ditto.py) and PARIS's (paris.py) samples."""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

from ..fileio import FileError, read_json_object, write_json
from ..layout import DATASET_FILE

EXPORT_STAMP = ".datagen-export.json"  # which dataset and format an export folder holds


class ExportFolderError(ValueError):
    """An --out that cannot take this export (one line)."""


@contextmanager
def export_folder(out: Path, data: Path, fmt: str):
    """The export's folder, stamped, for the export's writing (``claim_export_folder``); an export
    that fails before writing anything leaves no folder it made."""
    made = not out.exists()
    claim_export_folder(out, data, fmt)
    try:
        yield out
    except BaseException:
        if made and [p.name for p in out.iterdir()] == [EXPORT_STAMP]:
            (out / EXPORT_STAMP).unlink()
            out.rmdir()
        raise


def claim_export_folder(out: Path, data: Path, fmt: str) -> None:
    """An export goes into an empty folder or one of the same dataset's same export (written again,
    the same files). Into another's, the files of both would be read as one export: a Ditto or OPD
    trainer loads every sample the folder holds. ExportFolderError where it cannot."""
    meta = read_json_object(data / DATASET_FILE)
    stamp = {"format": fmt, "dataset": str(data.resolve()), "config_hash": meta.get("config_hash")}
    f = out / EXPORT_STAMP
    if out.exists() and not out.is_dir():
        raise ExportFolderError(f"--out {out}: a file; an export is a folder")
    if f.is_file():
        try:
            had = read_json_object(f)
            what = f"a {had.get('format')} export of {had.get('dataset')}"
        except FileError:
            had, what = None, f"an unreadable {EXPORT_STAMP}"
        if had != stamp:
            raise ExportFolderError(f"--out {out}: holds {what}; export {fmt} of {data} into a folder of its own")
    elif out.is_dir() and any(out.iterdir()):
        raise ExportFolderError(f"--out {out}: not empty and not an export of this dataset; export into a folder of its own")
    out.mkdir(parents=True, exist_ok=True)
    write_json(f, stamp)
