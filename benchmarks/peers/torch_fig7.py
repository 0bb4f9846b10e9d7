"""A hand-written torch peer of nnaug's fig7 loop, to measure the engines torch itself offers for it.

    python benchmarks/peers/torch_fig7.py --candidate compile_chunk --batch 1024 --steps 3000 --dtype float32
    python benchmarks/peers/torch_fig7.py --candidate eager --fig7     # one full 45 s run of fig7, float64

One sample of the loop is :func:`step`, :mod:`jax_fig7`'s member step written over the batch (members
first, every tensor (B, ...)) as a pure function: no operation writes into its inputs, so that
``torch.compile``, the higher-order ops and ``torch.export`` can trace it. As in the JAX peer each run
of samples in one mode of the schedule is a segment of its own (realigned at a switch-on); a segment is
cut into chunks of :data:`CHUNK` samples (whole groups of ``record_every``), each chunk one call of the
candidate's engine (:data:`CANDIDATES`), and what is left over runs eagerly:

* ``eager``: the python loop over the samples calling :func:`step`;
* ``compile_chunk``: ``torch.compile`` (inductor, C++ codegen) of a python-unrolled chunk;
* ``compile_chunk_cpp``: the same with ``cpp_wrapper`` (the wrapper that calls the kernels in C++ too);
* ``scan``: ``torch._higher_order_ops.scan`` over the chunk's groups of ``record_every`` samples, compiled;
* ``while_loop``: ``torch._higher_order_ops.while_loop`` over the same groups, compiled, the records a
  carried buffer;
* ``aoti``: the unrolled chunk exported (``torch.export``), compiled by AOTInductor into a package and
  called through ``aoti_load_package``.

``prepare`` compiles every mode the schedule has for the arguments' dtype and batch (so ``compile_s``
is the whole compilation); torch's on-disk caches are those of ``TORCHINDUCTOR_CACHE_DIR``.
"""

import argparse
import functools
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch._higher_order_ops import scan as scan_op
from torch._higher_order_ops import while_loop as while_loop_op

import fig7_setup as setup
from fig7_setup import D_LAG, I_V, I_Y, N_PLANT, N_U, N_Y, RING_U, RING_Y, SIGNALS, segments

#: samples per engine call: a short unrolled chunk for inductor and AOTInductor (its compilation grows faster than
#: the chunk: 20 samples took 213 s for one mode on 2 cores, 5 about 40 s), a long one for the loop ops
CHUNK = {"compile_chunk": 5, "compile_chunk_cpp": 5, "scan": 1000, "while_loop": 1000, "aoti": 5}
CANDIDATES = ("eager", *CHUNK)

#: one member's state, as in :mod:`jax_fig7`, with its shape after the batch dimension
STATE = {"x": (N_PLANT,), "x_lead": (), "x_m": (2,), "x_dc": (), "x_ad": (), "ring_u": (RING_U,),
         "ring_y": (RING_Y,), "W": (setup.N_CENTRES,), "z_f": (setup.N_CENTRES,)}


def parameters(blocks: setup.Blocks, gamma) -> dict[str, torch.Tensor]:
    """The blocks as tensors, with the σ-modification coefficients ``a``, ``c`` (B,) and the centres' squared norms."""
    p = {name: torch.as_tensor(np.asarray(v)) for name, v in blocks._asdict().items()}
    a, c = setup.sigma_mod_coefficients(gamma, blocks.phi.dtype)
    return {**p, "a": torch.as_tensor(a), "c": torch.as_tensor(c), "centres_sq": (p["centres_t"] ** 2).sum(0)}


def initial(batch: int, dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """Every member at rest."""
    return {name: torch.zeros((batch, *shape), dtype=dtype) for name, shape in STATE.items()}


def step(p: dict, s: dict, k: torch.Tensor, y_c: torch.Tensor, V_d: torch.Tensor, linear: bool, adaptive: bool,
         record: bool):
    """One sample of every member in one mode: the next state and, if ``record``, the signals (:data:`SIGNALS`),
    each (B,). ``k`` is the sample's index, ``y_c`` and ``V_d`` its inputs (0-d tensors)."""
    x, x_m, x_dc, x_ad, W, z_f = s["x"], s["x_m"], s["x_dc"], s["x_ad"], s["W"], s["z_f"]
    y = x[:, I_Y]
    zero = torch.zeros_like(y)
    ring_y = s["ring_y"].index_copy(1, (k % RING_Y).reshape(1), y[:, None])
    e = y_c - y
    lead = p["lead"]
    # open loop: the lead's state at rest, its output zero
    u_lc, x_lead = (lead[2] * s["x_lead"] + lead[3] * e, lead[0] * s["x_lead"] + lead[1] * e) if linear else \
        (zero, s["x_lead"])
    ytilde = x_m[:, 0] - y
    nu_dc = p["comp_dc"][2] * x_dc + p["comp_dc"][3] * ytilde
    y_ad = p["comp_ad"][2] * x_ad + p["comp_ad"][3] * ytilde
    if adaptive:
        lags = torch.arange(max(N_U, N_Y)) * D_LAG
        eta = torch.cat([torch.ones_like(x_m[:, :1]), x_m * p["inv_scale_xm"],
                         s["ring_u"].index_select(1, (k - 1 - lags[:N_U]) % RING_U) * p["inv_scale_u"],  # one late
                         ring_y.index_select(1, (k - lags[:N_Y]) % RING_Y) * p["inv_scale_y"]], 1)
        dist = (eta * eta).sum(1, keepdim=True) - 2 * (eta @ p["centres_t"]) + p["centres_sq"]
        phi = torch.exp(-dist * p["inv_two_width"])
        nu_ad = (W * phi).sum(1)
        u = u_lc + p["inv_d_r"] * nu_dc - p["inv_d_r"] * nu_ad  # u = u_lc + (nu_dc - nu_ad) / D_r
        W = p["a"][:, None] * W - (p["c"] * y_ad)[:, None] * z_f  # sigma-modification (31) on the filtered regressors
        z_f = z_f + p["spr_b"] * (phi - z_f)
    else:
        nu_ad, u = zero, u_lc
    x_free = x @ p["phi"].T + u[:, None] * p["gam_u"] + V_d * p["gam_d"]
    v = x_free[:, I_V]  # friction on disk 3: it sticks within the static level, else slides against Coulomb
    v_plus = torch.where(v > p["v_s"], v - p["v_c"], torch.where(v < -p["v_s"], v + p["v_c"], zero))
    state = {"x": x_free + (v_plus - v)[:, None] * p["gam_f"], "x_lead": x_lead,
             "x_m": x_m @ p["model_a"].T + u_lc[:, None] * p["model_b"],  # driven by u_lc: no hedging in fig7
             "x_dc": p["comp_dc"][0] * x_dc + p["comp_dc"][1] * ytilde,
             "x_ad": p["comp_ad"][0] * x_ad + p["comp_ad"][1] * ytilde,
             "ring_u": s["ring_u"].index_copy(1, (k % RING_U).reshape(1), u[:, None]), "ring_y": ring_y,
             "W": W, "z_f": z_f}
    return state, ((y, u, x_m[:, 0], nu_ad, torch.sqrt((W * W).sum(1))) if record else None)


def unrolled(p, s, k0, y_c, V_d, linear: bool, adaptive: bool, every: int):
    """``len(y_c)`` samples from index ``k0``, unrolled in python; the records (n / every, B) of each signal."""
    recs = []
    for i in range(y_c.shape[0]):
        s, rec = step(p, s, k0 + i, y_c[i], V_d[i], linear, adaptive, i % every == 0)
        recs += [rec] if rec else []
    return s, tuple(torch.stack(r) for r in zip(*recs))


def _unaliased(s_in: dict, s: dict, rec: tuple) -> tuple[dict, tuple]:
    """A loop op's body may return no view of its inputs: the states a mode leaves alone and the records, copied."""
    return {name: v.clone() if v is s_in[name] else v for name, v in s.items()}, tuple(r.clone() for r in rec)


def scanned(p, s, k0, y_c, V_d, linear: bool, adaptive: bool, every: int):
    """The same samples as :func:`unrolled`, a ``scan`` over the groups of ``every``, each group unrolled."""
    xs = {"k": k0 + torch.arange(y_c.shape[0]).reshape(-1, every), "y_c": y_c.reshape(-1, every),
          "V_d": V_d.reshape(-1, every)}

    def group(s_in, inp):
        s, rec = step(p, s_in, inp["k"][0], inp["y_c"][0], inp["V_d"][0], linear, adaptive, True)
        for i in range(1, every):
            s, _ = step(p, s, inp["k"][i], inp["y_c"][i], inp["V_d"][i], linear, adaptive, False)
        return _unaliased(s_in, s, rec)
    return scan_op(group, s, xs)


def looped(p, s, k0, y_c, V_d, linear: bool, adaptive: bool, every: int):
    """The same samples as :func:`unrolled`, a ``while_loop`` over the groups of ``every``; the records are a
    carried (n / every, B) buffer of each signal, written a row a group."""
    n_groups = y_c.shape[0] // every
    y_c, V_d = y_c.reshape(n_groups, every), V_d.reshape(n_groups, every)
    bufs = tuple(torch.zeros(n_groups, s["x"].shape[0], dtype=y_c.dtype) for _ in SIGNALS)

    def body(g, s_in, bufs):
        k, row = k0 + g * every, g.reshape(1)
        y_c_g, V_d_g = y_c.index_select(0, row)[0], V_d.index_select(0, row)[0]  # indexing by g: data-dependent
        s, rec = step(p, s_in, k, y_c_g[0], V_d_g[0], linear, adaptive, True)
        for i in range(1, every):
            s, _ = step(p, s, k + i, y_c_g[i], V_d_g[i], linear, adaptive, False)
        s, rec = _unaliased(s_in, s, rec)
        return g + 1, s, tuple(b.index_copy(0, row, r[None]) for b, r in zip(bufs, rec))
    _, s, bufs = while_loop_op(lambda g, s, bufs: g < n_groups, body, (torch.zeros((), dtype=torch.int64), s, bufs))
    return s, bufs


class _Chunk(torch.nn.Module):
    """:func:`unrolled` in one mode as a module, for ``torch.export``."""

    def __init__(self, linear: bool, adaptive: bool, every: int):
        super().__init__()
        self.mode = (linear, adaptive, every)

    def forward(self, p, s, k0, y_c, V_d):
        return unrolled(p, s, k0, y_c, V_d, *self.mode)


def _aoti(p, s, k0, y_c, V_d, mode) -> Callable:
    """The chunk of ``mode`` exported and compiled by AOTInductor into a package, loaded back."""
    program = torch.export.export(_Chunk(*mode), (p, s, k0, y_c, V_d), strict=False)
    path = str(Path(tempfile.mkdtemp(prefix="nnaug_aoti_")) / "chunk.pt2")  # a str: the package path is compared
    return torch._inductor.aoti_load_package(torch._inductor.aoti_compile_and_package(program, package_path=path))


def engine(candidate: str, p, s, k0, y_c, V_d, mode) -> Callable:
    """The call ``(p, s, k0, y_c, V_d) -> (s, recs)`` that runs one chunk in ``mode`` (linear, adaptive, every),
    compiled for these example arguments by calling it once."""
    if candidate == "aoti":
        fn = _aoti(p, s, k0, y_c, V_d, mode)
    else:
        body = {"compile_chunk": unrolled, "compile_chunk_cpp": unrolled, "scan": scanned, "while_loop": looped}
        options = {"cpp_wrapper": True} if candidate == "compile_chunk_cpp" else None
        fn = torch.compile(functools.partial(body[candidate], linear=mode[0], adaptive=mode[1], every=mode[2]),
                           fullgraph=True, dynamic=False, options=options)
    # grad mode as run() calls it (a compiled graph is guarded on it); each mode, dtype and batch is a graph of
    # the same code, more than dynamo's 8 by default in one process
    with torch.no_grad(), torch._dynamo.config.patch(recompile_limit=64):
        fn(p, s, k0, y_c, V_d)
    return fn


def prepare(blocks: setup.Blocks, gamma, y_c, V_d, linear_on, adaptive_on, record_every: int = 1,
            threads: int | None = None, candidate: str = "eager"):
    """Compile the loop with ``candidate``'s engine (:data:`CANDIDATES`) for these arguments and return the call
    that runs it from rest for each gain of ``gamma`` (B,): every ``record_every``-th sample of each of
    :data:`SIGNALS`, (B, T_rec). ``threads``: torch's intra-op threads (else as they are)."""
    if threads:
        torch.set_num_threads(threads)
    every = int(record_every)
    n = -(-CHUNK.get(candidate, 1) // every) * every  # whole groups of every
    p = parameters(blocks, gamma)
    dtype, batch = p["phi"].dtype, len(p["a"])
    modes = segments(linear_on, adaptive_on, every)
    inputs = torch.as_tensor(np.asarray(y_c), dtype=dtype), torch.as_tensor(np.asarray(V_d), dtype=dtype)
    ks = torch.arange(len(inputs[0]))
    chunks = {}
    if candidate != "eager":
        example = initial(batch, dtype), ks[0], torch.zeros(n, dtype=dtype), torch.zeros(n, dtype=dtype)
        for lin, ad in {(lin, ad) for k0, k1, lin, ad in modes if k1 - k0 >= n}:
            chunks[lin, ad] = engine(candidate, p, *example, (lin, ad, every))

    def segment(s, k0: int, k1: int, lin: bool, ad: bool, recs: list):
        cut = k1 - (k1 - k0) % n if (lin, ad) in chunks else k0  # whole chunks, then the rest eagerly
        for j in range(k0, cut, n):
            s, rec = chunks[lin, ad](p, s, ks[j], inputs[0][j:j + n], inputs[1][j:j + n])
            recs.append(rec)
        for k in range(cut, k1):
            s, rec = step(p, s, ks[k], inputs[0][k], inputs[1][k], lin, ad, (k - k0) % every == 0)
            recs += [tuple(r[None] for r in rec)] if rec else []
        return s

    @torch.no_grad()
    def run() -> dict[str, np.ndarray]:
        s, recs = initial(batch, dtype), []
        for k0, k1, lin, ad in modes:
            s = segment(setup.realign(s, torch) if ad and k0 > 0 else s, k0, k1, lin, ad, recs)
        return {name: np.ascontiguousarray(torch.cat(r).T.numpy()) for name, r in zip(SIGNALS, zip(*recs))}
    return run


def fig7(t_final: float = setup.T_FINAL, dtype=np.float64, gamma=setup.GAMMA,
         candidate: str = "eager") -> dict[str, np.ndarray]:
    """The fig7 experiment over ``[0, t_final)`` by ``candidate``: every sample of :data:`SIGNALS`, each (B, T),
    and ``t``."""
    return setup.fig7(functools.partial(prepare, candidate=candidate), t_final, dtype, gamma)


if __name__ == "__main__":
    cli = argparse.ArgumentParser(add_help=False)
    cli.add_argument("--candidate", choices=CANDIDATES, default="eager")
    args, sys.argv[1:] = cli.parse_known_args()
    setup.main(f"torch_{args.candidate}", functools.partial(prepare, candidate=args.candidate), __doc__)
