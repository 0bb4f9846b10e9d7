"""What a run writes in its directory (trajectory.npz, metrics.json, tb/ and plots/) and a sweep at its root
(summary.csv)."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

#: signals written to trajectory.npz and logged to TensorBoard
SIGNALS = ("t", "y", "y_m", "y_c", "y_nom", "u", "delta", "u_h", "w_norm", "ytilde", "y_ad", "nu_ad", "nu_dc",
           "u_lc")


def _atomic(path: Path, write) -> None:
    """Write through a temporary file in the same folder, then rename over ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def save_trajectory(path: Path, signals: dict[str, np.ndarray]) -> None:
    """``trajectory.npz``: each signal (T,) for one member, (B, T) for a batch; ``t`` is (T,)."""
    arrays = {k: (v[0] if v.ndim == 2 and v.shape[0] == 1 else v) for k, v in signals.items() if k in SIGNALS}
    _atomic(path, lambda f: np.savez(f, **arrays))


def _strict(x):
    """NaN and infinities as null, so the file is strict JSON."""
    if isinstance(x, dict):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_strict(v) for v in x]
    return None if isinstance(x, float) and not math.isfinite(x) else x


def save_json(path: Path, data: dict) -> None:
    _atomic(path, lambda f: f.write(json.dumps(_strict(data), indent=2, allow_nan=False).encode()))


def save_csv(path: Path, rows: list[dict]) -> None:
    """Rows of a table as CSV, one column per key in the order keys first appear; a key a row lacks, or a
    ``None``, is an empty cell."""
    columns = list(dict.fromkeys(k for row in rows for k in row))
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    _atomic(path, lambda f: f.write(text.getvalue().encode()))
