"""Tick logs in batches: one ``tick_batches`` row holds a few hundred ticks as one ``.npy`` record array.

A batch is a mapping ``column -> (n,) array`` with the control loop's columns (``t``, ``axis_0``,
``axis_1``, ``gripper_cmd``, buttons, ``mode``, ``q_i``, ``qdot_i``, ``qdot_cmd_i``, ``ee_*``,
``gripper_pos``, ``obj_<name>_*``); every column has the same length. Arrays are stored with their
own dtype (float64 for measurements, integers for modes and buttons) and read back without pickle.

A batch is written as one numpy structured array (a field per column, ``np.save``): one header
and one block of rows. Earlier versions wrote an ``.npz`` archive, one zip member per column
(about fifty), first deflated and then stored; the archive's per-member headers, checksums and
``.npy`` headers made it ten times the cost (2.2-2.6 ms against 0.25 ms a batch of a second of
``pick_place``, on the web server's storage thread, once per running session per second) and a
quarter larger (50.7 against 39.2 kB); deflate saves under a fifth of float64 state.
:func:`decode_batch` reads all three, so batches stored by earlier versions read back unchanged.
"""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np

from server.kernel.errors import TeleopStudyError

#: The ``encoding`` recorded with a batch written now (earlier batches say ``npz``).
ENCODING = "npy-records"
#: A batch larger than this is refused (the loop flushes every few hundred ticks).
MAX_TICKS_PER_BATCH = 10_000
MAX_COLUMNS = 512


class TickBatchError(TeleopStudyError, ValueError):
    """A tick batch is empty, ragged, non-numeric or too large."""


def check_batch(columns: Mapping[str, np.ndarray]) -> tuple[dict[str, np.ndarray], int]:
    """Validate a batch and return it as 1-D numeric arrays with its tick count."""
    if not columns:
        raise TickBatchError("a tick batch needs at least one column")
    if "t" not in columns:
        raise TickBatchError(f"a tick batch needs a 't' column; got {sorted(columns)[:10]}")
    if len(columns) > MAX_COLUMNS:
        raise TickBatchError(f"a tick batch has at most {MAX_COLUMNS} columns, got {len(columns)}")
    arrays: dict[str, np.ndarray] = {}
    lengths = set()
    for name, values in columns.items():
        if not isinstance(name, str) or not name or len(name) > 64:
            raise TickBatchError(f"tick column names must be 1-64 character strings, got {name!r}")
        array = np.asarray(values)
        if array.ndim != 1:
            raise TickBatchError(f"tick column {name!r} must be 1-D, got shape {array.shape}")
        if array.dtype.kind not in "biuf":
            raise TickBatchError(f"tick column {name!r} must be numeric, got dtype {array.dtype}")
        arrays[name] = array
        lengths.add(array.shape[0])
    if len(lengths) != 1:
        raise TickBatchError(f"tick columns must have equal lengths, got {sorted(lengths)}")
    n = lengths.pop()
    if not 1 <= n <= MAX_TICKS_PER_BATCH:
        raise TickBatchError(f"a tick batch holds 1..{MAX_TICKS_PER_BATCH} ticks, got {n}")
    if not np.all(np.isfinite(arrays["t"].astype(float))):
        raise TickBatchError("tick times 't' must be finite")
    return arrays, n


def encode_batch(columns: Mapping[str, np.ndarray]) -> tuple[bytes, list[str], int]:
    """Encode a batch; returns the blob, the column names in order, and the tick count."""
    arrays, n = check_batch(columns)
    records = np.empty(n, dtype=[(name, array.dtype) for name, array in arrays.items()])
    for name, array in arrays.items():
        records[name] = array
    buffer = io.BytesIO()
    np.save(buffer, records, allow_pickle=False)
    return buffer.getvalue(), list(arrays), n


def decode_batch(blob: bytes) -> dict[str, np.ndarray]:
    """The columns of a stored batch (a record array, or an ``.npz`` of earlier versions)."""
    loaded = np.load(io.BytesIO(blob), allow_pickle=False)
    if isinstance(loaded, np.ndarray):
        if loaded.dtype.names is None or loaded.ndim != 1:
            raise TickBatchError(f"a stored tick batch must be a 1-D record array, got {loaded.dtype} {loaded.shape}")
        return {name: np.ascontiguousarray(loaded[name]) for name in loaded.dtype.names}
    with loaded as archive:
        return {name: archive[name] for name in archive.files}
