"""The registry of raw layouts: name -> reader. Add a new layout's reader here."""

from __future__ import annotations

from .imeta_hdf5 import ImetaHdf5Reader
from .raw import RawReader

READERS: dict[str, type] = {ImetaHdf5Reader.name: ImetaHdf5Reader}
READER_NAMES = tuple(READERS)


def get_reader(name: str, **options) -> RawReader:
    """A reader by layout name; `options` go to its constructor (e.g. `raw_fps`, `colour_order`)."""
    if name not in READERS:
        raise ValueError(f"Unknown raw layout '{name}'. Known layouts: {sorted(READERS)}")
    return READERS[name](**options)
