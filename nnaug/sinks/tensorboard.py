"""TensorBoard logging of a run: one event folder, ``<run dir>/tb``.

Everything is logged from the finished trajectory: scalars of every recorded signal, histograms
of the weights, the end-of-run figures, a custom-scalars layout and the hparams. A batch of B > 1
members logs member ``i`` under ``member_<i>/``, and the layout adds one chart per signal that
overlays all members.

The scalars, histograms and images, nearly all of the bytes, are written in one go to event
files of their own beside the writer's (:func:`write_events`): TensorBoard's writer checksums each
record in pure Python (~150 µs for the 12 scalars of one step), which here is done for all short
records at once with numpy; the long ones (the images) keep TensorBoard's checksum. The writer
itself keeps the custom-scalars layout and the hparams.
"""

from __future__ import annotations

import itertools
import os
import re
import socket
import struct
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from PIL import Image
from tensorboard.compat.proto.event_pb2 import Event
from tensorboard.compat.proto.summary_pb2 import HistogramProto, Summary
from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c as tb_masked_crc32c
from torch.utils.tensorboard import SummaryWriter

from nnaug.callbacks import flatten

#: logged scalars, tag -> trajectory key
SCALARS = {"signals/y": "y", "signals/y_m": "y_m", "signals/y_c": "y_c", "signals/y_nom": "y_nom",
           "errors/ytilde": "ytilde", "errors/y_ad": "y_ad", "control/u": "u", "control/delta": "delta",
           "control/u_h": "u_h", "control/nu_ad": "nu_ad", "control/nu_dc": "nu_dc", "weights/w_norm": "w_norm"}
#: custom-scalars charts: title -> tags drawn together
CHARTS = {"output: y, y_m, y_c, y_nom (rad)": ["signals/y", "signals/y_m", "signals/y_c", "signals/y_nom"],
          "control: u, delta, u_h (V)": ["control/u", "control/delta", "control/u_h"]}
#: histogram tag of the adapted parameter ``name`` (``W``, ``V``, ...)
WEIGHTS = "weights/{}"
#: buckets of a weight histogram (TensorBoard's viewer re-bins to about 30)
BINS = 20


def open_writer(run_dir: Path) -> SummaryWriter:
    return SummaryWriter(log_dir=str(run_dir / "tb"))


def _crc_table() -> np.ndarray:
    """Byte table of CRC-32C (Castagnoli, reflected polynomial 0x82F63B78)."""
    table = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        table = np.where(table & 1, (table >> 1) ^ np.uint32(0x82F63B78), table >> 1)
    return table


_CRC_TABLE = _crc_table()
#: numbers the event files this process writes, so that no two share a name
_FILE_NUMBER = itertools.count()


#: bytes from which a record's CRC goes through TensorBoard's own function: the numpy one costs a
#: step (~10 us) per byte position, TensorBoard's ~0.25 us a byte (``bench_overheads.py``, ``crc``: a
#: 60 kB image 626 ms against 15 ms; 4500 scalar records of 300 bytes 11 ms against 297 ms)
LONG_RECORD = 4096


def masked_crc32c(records: list[bytes]) -> np.ndarray:
    """TFRecord's masked CRC-32C of each of ``records``: for the short ones all at once, one numpy
    step per byte position over the records that long; for the long ones TensorBoard's own."""
    long = np.array([len(r) > LONG_RECORD for r in records], dtype=bool)
    out = np.empty(len(records), dtype=np.uint32)
    out[long] = [tb_masked_crc32c(records[i]) for i in np.flatnonzero(long).tolist()]
    out[~long] = _masked_crc32c_short([records[i] for i in np.flatnonzero(~long).tolist()])
    return out


def _masked_crc32c_short(records: list[bytes]) -> np.ndarray:
    """:func:`masked_crc32c` of short records, one numpy step per byte position."""
    lengths = np.array([len(r) for r in records], dtype=np.int64)
    order = np.argsort(-lengths, kind="stable")
    width = int(lengths.max(initial=0))
    buf = np.zeros((len(records), width), dtype=np.uint8)
    buf[np.arange(width) < lengths[:, None]] = np.frombuffer(b"".join(records), dtype=np.uint8)
    buf, active = buf[order], np.searchsorted(-lengths[order], -np.arange(width), side="left")  # length > j
    crc = np.full(len(records), 0xFFFFFFFF, dtype=np.uint32)
    for j, n in enumerate(active.tolist()):
        crc[:n] = _CRC_TABLE[(crc[:n] ^ buf[:n, j]) & 0xFF] ^ (crc[:n] >> 8)
    crc ^= np.uint32(0xFFFFFFFF)
    masked = ((crc >> 15) | (crc << 17)) + np.uint32(0xA282EAD8)  # uint32: wraps as the mask needs
    out = np.empty_like(masked)
    out[order] = masked
    return out


def write_events(writer: SummaryWriter, events: list[Event], suffix: str) -> Path:
    """Write ``events`` as one event file ``events.out.tfevents.<time>.<host>.<pid>.<n><suffix>`` in
    the writer's folder (TFRecord framing: length, its CRC, data, its CRC); returns its path."""
    now = time.time()
    data = [Event(wall_time=now, file_version="brain.Event:2").SerializeToString()]
    data += [e.SerializeToString() for e in events]
    headers = [struct.pack("<Q", len(d)) for d in data]
    crcs = masked_crc32c(headers + data).tolist()
    n = len(data)
    name = f"events.out.tfevents.{int(now):010d}.{socket.gethostname()}.{os.getpid()}.{next(_FILE_NUMBER)}{suffix}"
    path = Path(writer.log_dir) / name
    path.write_bytes(b"".join(h + struct.pack("<I", ch) + d + struct.pack("<I", cd)
                              for h, ch, d, cd in zip(headers, crcs[:n], data, crcs[n:])))
    return path


def _tag(tag: str, b: int, batch: int) -> str:
    return tag if batch == 1 else f"member_{b}/{tag}"


def _steps(t: np.ndarray, dt: float) -> list[int]:
    return np.round(np.asarray(t) / dt).astype(np.int64).tolist()


def log_trajectory(writer: SummaryWriter, sig: dict[str, np.ndarray], dt: float, every: float) -> None:
    """Scalars every ``every`` seconds of simulated time; the step is the sample index.

    All tags of one step go out as one summary (``add_scalar`` per value costs ~20x more), all
    steps as one event file (:func:`write_events`).
    ``sig`` holds (T,) arrays for one member or (B, T) for a batch; a (T,) signal of a batch (the
    command, shared) is logged for every member.
    """
    stride = max(1, round(every / dt))
    t = sig["t"]
    idx = np.arange(0, len(t), stride)
    batch = max(np.atleast_2d(sig[key]).shape[0] for key in SCALARS.values())
    tags, values = [], []
    for tag, key in SCALARS.items():
        for b, row in enumerate(np.broadcast_to(np.atleast_2d(sig[key]), (batch, len(t)))):
            tags.append(_tag(tag, b, batch))
            values.append(row[idx])
    values = np.asarray(values, dtype=np.float64)
    events = [Event(wall_time=wall, step=step, summary=Summary(value=[
        Summary.Value(tag=tag, simple_value=v) for tag, v in zip(tags, values[:, j].tolist())]))
        for j, (step, wall) in enumerate(zip(_steps(t[idx], dt), t[idx].tolist()))]
    write_events(writer, events, "signals")


def histograms(w: np.ndarray, bins: int = BINS) -> list[HistogramProto | None]:
    """Histograms of each row of ``w`` (N, n) on ``bins`` equal buckets over its range.

    Vectorised over the rows (~10 µs a row instead of ~0.6 ms for ``add_histogram(bins="auto")``);
    a row with a non-finite value gives None. The buckets follow TensorBoard's convention:
    right edges, after an empty bucket whose limit is the row minimum.
    """
    w = np.asarray(w, dtype=np.float64)
    lo, hi = w.min(1), w.max(1)
    flat = hi == lo  # as numpy: a constant row spans [v - 0.5, v + 0.5]
    lo, hi = np.where(flat, lo - 0.5, lo), np.where(flat, hi + 0.5, hi)
    with np.errstate(invalid="ignore", over="ignore"):
        k = np.clip(((w - lo[:, None]) / (hi - lo)[:, None] * bins).astype(np.int64), 0, bins - 1)
        counts = np.zeros((len(w), bins), dtype=np.int64)
        np.add.at(counts, (np.arange(len(w))[:, None], k), 1)
        edges = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, bins + 1)
        sums, squares = w.sum(1), np.einsum("ij,ij->i", w, w)
    finite = np.isfinite(w).all(1) & np.isfinite(hi - lo)
    return [HistogramProto(min=float(w[i].min()), max=float(w[i].max()), num=w.shape[1], sum=float(sums[i]),
                           sum_squares=float(squares[i]), bucket_limit=edges[i].tolist(),
                           bucket=[0.0, *counts[i].tolist()]) if finite[i] else None
            for i in range(len(w))]


def log_weights(writer: SummaryWriter, times: np.ndarray, weights: Mapping[str, np.ndarray], dt: float) -> None:
    """Histograms of the parameter snapshots ``weights[name]`` (S, B, ...) taken at ``times`` (S,),
    tagged ``weights/<name>``.

    The step is the sample index, as for the scalars; a non-finite snapshot is left out.
    """
    S, batch = len(times), next(iter(weights.values())).shape[1]
    hists = {name: histograms(w.reshape(S * batch, -1)) for name, w in weights.items()}
    events = []
    for s, step in enumerate(_steps(times, dt)):
        values = [Summary.Value(tag=_tag(WEIGHTS.format(name), b, batch), histo=h)
                  for name, hs in hists.items() for b, h in enumerate(hs[s * batch:(s + 1) * batch]) if h is not None]
        if values:
            events.append(Event(wall_time=float(times[s]), step=step, summary=Summary(value=values)))
    write_events(writer, events, "weights")


def log_images(writer: SummaryWriter, paths: list[Path], step: int) -> None:
    """The PNG files ``paths`` as images ``plots/<stem>``, their bytes as written (no re-encoding)."""
    if not paths:
        return
    values = []
    for path in paths:
        with Image.open(path) as img:
            width, height = img.size
            channels = len(img.getbands())
        values.append(Summary.Value(tag=f"plots/{path.stem}", image=Summary.Image(
            height=height, width=width, colorspace=channels, encoded_image_string=path.read_bytes())))
    write_events(writer, [Event(wall_time=time.time(), step=step, summary=Summary(value=values))], "images")


def layout(batch: int) -> dict:
    """The custom-scalars layout of a run of ``batch`` members.

    One member: the charts of :data:`CHARTS`. A batch: those charts for each member, and a
    category ``members`` with one chart per signal overlaying every member.
    """
    def pattern(tags, b):
        return [re.escape(_tag(tag, b, batch)) + "$" for tag in tags]
    if batch == 1:
        return {"response": {title: ["Multiline", pattern(tags, 0)] for title, tags in CHARTS.items()}}
    out = {f"member_{b}": {title: ["Multiline", pattern(tags, b)] for title, tags in CHARTS.items()}
           for b in range(batch)}
    out["members"] = {f"{tag}: every member": ["Multiline", [r"member_\d+/" + re.escape(tag) + "$"]]
                      for tag in SCALARS}
    return out


def hparams(config: Mapping) -> dict:
    """A configuration as hparams: dotted keys (``update_law.gamma``), lists as their ``str``
    (hparams take scalars only)."""
    scalar = (bool, int, float, str, type(None))
    return {k: v if isinstance(v, scalar) else str(v) for k, v in flatten(config).items()}


def hparam_metrics(result: dict) -> dict[str, float]:
    """The final metrics of a run as hparams metrics: ``metrics/<group>/<phase>/<metric>`` for each
    per-phase metric (groups ``phases``, ``baseline``, ``ratio``), and the run-level figures."""
    out = {"metrics/diverged": float(result["status"] == "diverged"), "metrics/w_norm_final": result["w_norm_final"],
           "metrics/loop_wall_s": result["loop_wall_s"]}
    for group in ("phases", "baseline", "ratio"):
        for phase, entry in result.get(group, {}).items():
            out.update({f"metrics/{group}/{phase}/{k}": float(v) for k, v in entry.items()})
    return out


def log_hparams(writer: SummaryWriter, config: Mapping, result: dict) -> None:
    """The flattened ``config`` against the final metrics, in the run's own folder (``run_name="."``),
    so that the runs of a sweep line up in the HPARAMS tab when TensorBoard is pointed at the sweep."""
    writer.add_hparams(hparams(config), hparam_metrics(result), run_name=".")
