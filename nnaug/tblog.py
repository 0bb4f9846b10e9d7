"""TensorBoard logging of a run: one event folder, ``<run dir>/tb``."""

from pathlib import Path

import numpy as np
from tensorboard.compat.proto.summary_pb2 import Summary
from torch.utils.tensorboard import SummaryWriter

#: logged scalars, tag -> trajectory key
SCALARS = {"signals/y": "y", "signals/y_m": "y_m", "signals/y_c": "y_c", "signals/y_nom": "y_nom",
           "errors/ytilde": "ytilde", "errors/y_ad": "y_ad", "control/u": "u", "control/delta": "delta",
           "control/u_h": "u_h", "control/nu_ad": "nu_ad", "control/nu_dc": "nu_dc", "weights/w_norm": "w_norm"}


def open_writer(run_dir: Path) -> SummaryWriter:
    return SummaryWriter(log_dir=str(run_dir / "tb"))


def log_trajectory(writer: SummaryWriter, sig: dict[str, np.ndarray], dt: float, every: float) -> None:
    """Scalars every ``every`` seconds of simulated time; the step is the sample index.

    All tags of one step go out as one summary (``add_scalar`` per value costs ~20x more). A batch
    of B members logs each member under ``member_<i>/``.
    """
    stride = max(1, round(every / dt))
    t = sig["t"]
    idx = np.arange(0, len(t), stride)
    steps = np.round(t[idx] / dt).astype(np.int64)
    tags, values = [], []
    for tag, key in SCALARS.items():
        x = np.atleast_2d(sig[key])
        for b, row in enumerate(x):
            tags.append(tag if x.shape[0] == 1 else f"member_{b}/{tag}")
            values.append(row[idx])
    values = np.asarray(values, dtype=np.float64)
    file_writer = writer._get_file_writer()
    for j, step in enumerate(steps.tolist()):
        summary = Summary(value=[Summary.Value(tag=tag, simple_value=v) for tag, v in zip(tags, values[:, j].tolist())])
        file_writer.add_summary(summary, step, float(t[idx[j]]))
