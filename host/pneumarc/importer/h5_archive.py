"""The lab logger's monthly HDF5 archives (``experiments/YYYY_Month.h5``) as import sources:
:func:`list_experiments`, and :func:`read_experiment` (which gives the layout); every problem
is a one-line PneumaError.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.importer.log_import import SourceTable, file_sha256

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
ATTRS = (
    "timestamp",
    "wave_function",
    "experiment_type",
    "arduino_ids",
    "target_pressures",
    "target_pressures_psi",
    "mocap_enabled",
    "description",
    "sample_count",
    "duration_seconds",
)


def is_hdf5(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` ends in .h5/.hdf5 or starts with the HDF5 signature."""
    p = Path(path)
    if p.suffix.lower() in (".h5", ".hdf5"):
        return True
    try:
        with open(p, "rb") as f:
            return f.read(8) == HDF5_SIGNATURE
    except OSError:
        return False


def _plain(v: Any) -> Any:
    """An attribute as JSON-able data: bytes decoded, arrays as lists, numpy scalars as Python."""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()] if v.ndim else _plain(v.item())
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return _plain(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None  # the sidecar is strict JSON
    return v


def _h5py() -> Any:
    try:
        import h5py
    except ImportError:
        raise PneumaError("reading HDF5 archives needs h5py: pip install h5py (requirements.txt)") from None
    return h5py


def _open(path: Path) -> Any:
    h5py = _h5py()
    if not path.exists():
        raise PneumaError(f"{path} not found")
    if path.is_dir():
        raise PneumaError(f"{path} is a folder: give the archive's .h5 file")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        reason = str(e).split("(", 1)[-1].rstrip(")") if "(" in str(e) else str(e)
        raise PneumaError(f"{path}: not a readable HDF5 archive ({reason})") from None


@contextlib.contextmanager
def _damaged(where: str) -> Iterator[None]:
    """h5py's errors on a damaged file (OSError, KeyError, ...) as one line naming the place."""
    try:
        yield
    except PneumaError:
        raise
    except (OSError, KeyError, ValueError, RuntimeError, TypeError) as e:
        reason = str(e).strip("'\"") or type(e).__name__
        raise PneumaError(f"{where}: the archive is damaged ({reason})") from None


def _group(f: Any, path: Path, name: str) -> Any:
    import h5py

    names = sorted(k for k in f if isinstance(f[k], h5py.Group))
    if name not in f or not isinstance(f[name], h5py.Group):
        shown = ", ".join(names[:8]) + (f", ... ({len(names)} in all)" if len(names) > 8 else "")
        raise PneumaError(f"{path}: no experiment {name!r} (it has: {shown or 'none'}); --list lists them")
    return f[name]


def _columns(g: Any, where: str) -> tuple[list[str], Any]:
    import h5py

    if "data" not in g or not isinstance(g["data"], h5py.Dataset):
        raise PneumaError(f"{where}: no 'data' dataset in the experiment's group")
    ds = g["data"]
    if "columns" not in g.attrs:
        raise PneumaError(f"{where}: the group has no 'columns' attribute naming the data's columns")
    raw = _plain(g.attrs["columns"])
    names = [str(c).strip() for c in (raw if isinstance(raw, list) else [raw])]
    if ds.ndim != 2:
        raise PneumaError(f"{where}: 'data' has {ds.ndim} dimensions, expected 2 (rows x columns)")
    if len(names) != ds.shape[1]:
        raise PneumaError(f"{where}: the 'columns' attribute names {len(names)} columns, the data has {ds.shape[1]}")
    return names, ds


def list_experiments(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """One dict per experiment group: name, rows, columns, waveform, timestamp (None when absent)."""
    import h5py

    p = Path(path)
    with _open(p) as f, _damaged(str(p)):
        out = []
        for name in sorted(k for k in f if isinstance(f[k], h5py.Group)):
            g = f[name]
            ds = g.get("data")
            rows = int(ds.shape[0]) if isinstance(ds, h5py.Dataset) and ds.ndim == 2 else None
            cols = _plain(g.attrs["columns"]) if "columns" in g.attrs else None
            out.append(
                {
                    "name": name,
                    "rows": rows,
                    "columns": len(cols) if isinstance(cols, list) else None,
                    "waveform": _plain(g.attrs.get("wave_function", g.attrs.get("experiment_type"))),
                    "timestamp": _plain(g.attrs.get("timestamp")),
                }
            )
        return out


def read_experiment(path: str | os.PathLike[str], name: str) -> tuple[SourceTable, dict[str, Any]]:
    """The experiment ``name`` of the archive ``path``: its columns, and its attributes for the metadata.

    One group per experiment (``exp_041_axial_Nov12_15h17m``) holds a 2-D dataset ``data`` (one row
    per logger tick) whose column names are the group's ``columns`` attribute, and attributes
    ``timestamp``, ``wave_function`` (``experiment_type`` in some logger versions), ``arduino_ids``,
    ``target_pressures`` (``target_pressures_psi``), ``mocap_enabled`` (Jeevan-HM/Soft-Robotic-Arm
    main.py ``DataLogger``; experiments/h5_to_csv.py reads them back).
    """
    p = Path(path)
    where = f"{p}:{name}"
    with _open(p) as f, _damaged(where):
        g = _group(f, p, name)
        names, ds = _columns(g, where)
        if ds.dtype.kind not in "fiub":
            raise PneumaError(f"{where}: 'data' holds {ds.dtype}, expected numbers")
        data = np.asarray(ds[()], dtype=float)
        attrs = {k: _plain(g.attrs[k]) for k in ATTRS if k in g.attrs}
    if data.shape[0] == 0:
        raise PneumaError(f"{where}: 'data' has no rows")
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        raise PneumaError(f"{where}: column {dup[0]!r} appears {names.count(dup[0])} times in 'columns'")
    data[~np.isfinite(data)] = np.nan
    cols = {c: data[:, j].copy() for j, c in enumerate(names)}
    archive = {"file": p.name, "experiment": name, **attrs}
    archive.setdefault("wave_function", attrs.get("experiment_type"))
    table = SourceTable(p, f"{p.name}:{name}", names, cols, int(data.shape[0]), 0, file_sha256(p))
    return table, archive
