"""What the hand-written peers of the fig7 loop share: the sampled blocks, the scenario and the CLI.

The closed loop of Fig. 1 of Calise, Yang & Craig (2004) in the Fig. 7 experiment, set up the way a
researcher would by hand, from the paper's numbers (those of nnaug's ``configs/``): each block is
sampled on its own with python-control and numpy, untimed. The plant (53) is sampled by its RK4
one-step map with the inputs held; the lead (57), the plant model (55), the error compensator (58)
and the SPR filter 1/(s+1) by ``control.c2d`` (ZOH). Only the RBF centres come from nnaug (its
``GaussianRBF`` constructor), so that the peers and nnaug simulate the same network (59).

The members of a batch differ in their adaptation gain Γ, spread as ``benchmarks/bench_loop.py
--vary gamma`` spreads them (:func:`gains`).
"""

import argparse
import itertools
import json
import math
import resource
import statistics
import time
from collections import namedtuple
from collections.abc import Callable

import control as ct
import numpy as np

from nnaug.approximators import GaussianRBF

DT = 1e-3  # sample time (s)

# plant (53), the three-disk torsional pendulum with friction on the driven disk 3 (configs/plant/torsional.yaml)
J, K_SHAFT, B_DAMP, K_VT, K_D = 0.010381, 2.6574, 0.0018540, 0.42, 0.05
COULOMB, STICTION = 0.006, 0.008  # N·m
I_Y, I_V = 2, 5  # state indices of disk 3's angle (the output y) and velocity (where friction acts)
N_PLANT = 6
# plant model (55) K_n / (s (s + c)), lead (57) for omega_n = 5, error compensator (58)
K_N, C_MODEL = 13.49, 0.1786
LEAD = (1.853, 8.0, 0.1786)  # K1, a1, b1
NUM_DC, NUM_AD, DEN_COMP = (427.0, 1468.88), (40.0, 200.0), (1.0, 42.6)
# features (18): eta = [1, x_m / s_x, u(k-1-i d) / s_u (i < N_U), y(k-i d) / s_y (i < N_Y)]
N_U, N_Y, D_LAG = 3, 6, 100  # d = 0.1 s in samples
SCALE_XM, SCALE_U, SCALE_Y = (0.5, 3.0), 1.0, 0.5
N_ETA = 1 + len(SCALE_XM) + N_U + N_Y
RING_U, RING_Y = 256, 512  # ring buffers of u and y, longer than the lags read (1 + (N_U-1) d and (N_Y-1) d)
# RBF network (59) and the sigma-modification law (31)
N_CENTRES, WIDTH, SEED = 78, 2.2360679775, 0
GAMMA, SIGMA = 100.0, 0.5
# Fig. 7 scenario: lead on from 7 s, adaptive element on in [14, 22) and [29, 45)
T_FINAL, LINEAR_ON, WINDOWS = 45.0, 7.0, ((14.0, 22.0), (29.0, 45.0))

#: the signals a peer records: ‖Ŵ‖ after the sample's update; nu_ad zero while the element is off
SIGNALS = ("y", "u", "y_m", "nu_ad", "w_norm")

#: the sampled blocks of the loop, every array and scalar in the loop's dtype
Blocks = namedtuple("Blocks", [
    "phi", "gam_u", "gam_d", "gam_f",  # plant: x+ = phi x + gam_u delta + gam_d V_d; friction column / (dv/df)
    "v_c", "v_s",  # velocity changes of disk 3 that the Coulomb and static levels make in one step
    "lead", "comp_dc", "comp_ad",  # first-order blocks, (A, B, C, D) each
    "model_a", "model_b",  # model (55), x_m = [y_m, dy_m]
    "inv_d_r",  # 1 / D_r, D_r = C_m A_m B_m (eq. 6)
    "spr_b",  # SPR filter: z+ = z + spr_b (phi - z)
    "centres_t", "inv_two_width",  # RBF centres (N_ETA, N_CENTRES) and 1 / (2 sigma)
    "inv_scale_xm", "inv_scale_u", "inv_scale_y",
])

#: ``prepare(blocks, gamma, y_c, V_d, linear_on, adaptive_on, record_every, threads)``: a peer compiles its
#: loop for these arguments and returns the call that runs it, giving ``{signal: (B, T_rec)}``
Prepare = Callable[..., Callable[[], dict[str, np.ndarray]]]


def _first_order(num, den) -> np.ndarray:
    """``(A, B, C, D)`` of ``control.c2d`` (ZOH) of the first-order transfer function ``num / den``."""
    sysd = ct.c2d(ct.tf2ss(ct.tf(list(num), list(den))), DT, "zoh")
    if sysd.nstates != 1:
        raise AssertionError(f"{num}/{den}: not first order")
    return np.array([sysd.A[0, 0], sysd.B[0, 0], sysd.C[0, 0], sysd.D[0, 0]])


def plant_rk4() -> tuple[np.ndarray, np.ndarray]:
    r"""One classical RK4 step of the plant (53), :math:`\dot x = Ax + Bw` with :math:`w = [\delta, V_d, f]`
    held over the step, as the linear map :math:`x^+ = \Phi x + \Gamma w`.

    The step is applied to the state augmented with the held input, :math:`\dot w = 0`, starting from
    the identity; its columns are then :math:`[\Phi\; \Gamma]`.
    """
    stiffness = K_SHAFT * np.array([[1.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-stiffness / J, -B_DAMP / J * np.eye(3)]])
    B = np.zeros((N_PLANT, 3))
    B[5, 0], B[3, 1], B[5, 2] = K_VT / J, K_D / J, 1.0 / J
    F = np.zeros((N_PLANT + 3, N_PLANT + 3))
    F[:N_PLANT, :N_PLANT], F[:N_PLANT, N_PLANT:] = A, B
    z = np.eye(N_PLANT + 3)
    k1 = F @ z
    k2 = F @ (z + DT / 2 * k1)
    k3 = F @ (z + DT / 2 * k2)
    k4 = F @ (z + DT * k3)
    step = z + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return step[:N_PLANT, :N_PLANT], step[:N_PLANT, N_PLANT:]


def sampled_blocks(dtype=np.float64) -> Blocks:
    r"""Every block of the fig7 loop sampled (the plant's RK4 map, python-control ZOH for the rest), in ``dtype``.

    Friction acts at velocity level: the friction torque :math:`f` held over a step changes disk 3's
    velocity by :math:`g f`, :math:`g = \Gamma_{v,f}`, so the Coulomb and static levels become the
    velocity changes ``v_c``, ``v_s`` and ``gam_f`` is the friction column of :math:`\Gamma` over :math:`g`.
    """
    phi, gam = plant_rk4()
    g = gam[I_V, 2]
    model_c = ct.ss([[0.0, 1.0], [0.0, -C_MODEL]], [[0.0], [K_N]], [[1.0, 0.0]], 0)
    model = ct.c2d(model_c, DT, "zoh")
    d_r = (model_c.C @ model_c.A @ model_c.B).item()  # relative degree 2
    K1, a1, b1 = LEAD
    spr = ct.c2d(ct.tf2ss(ct.tf([1.0], [1.0, 1.0])), DT, "zoh")
    spr_b = spr.B[0, 0] * spr.C[0, 0]
    if not math.isclose(spr.A[0, 0] + spr_b, 1.0, abs_tol=1e-12):
        raise AssertionError("the SPR filter must have unit DC gain")
    centres = GaussianRBF(N_ETA, n_centers=N_CENTRES, width=WIDTH, seed=SEED).centers.numpy()
    f = np.dtype(dtype).type
    arr = lambda x: np.ascontiguousarray(x, dtype=dtype)  # noqa: E731
    return Blocks(
        phi=arr(phi), gam_u=arr(gam[:, 0]), gam_d=arr(gam[:, 1]), gam_f=arr(gam[:, 2] / g),
        v_c=f(COULOMB * g), v_s=f(STICTION * g),
        lead=arr(_first_order([K1, K1 * b1], [1.0, a1])), comp_dc=arr(_first_order(NUM_DC, DEN_COMP)),
        comp_ad=arr(_first_order(NUM_AD, DEN_COMP)), model_a=arr(model.A), model_b=arr(model.B[:, 0]),
        inv_d_r=f(1.0 / d_r), spr_b=f(spr_b), centres_t=arr(centres.T), inv_two_width=f(1.0 / (2.0 * WIDTH)),
        inv_scale_xm=arr(1.0 / np.array(SCALE_XM)), inv_scale_u=f(1.0 / SCALE_U), inv_scale_y=f(1.0 / SCALE_Y),
    )


def grid(t_final: float = T_FINAL) -> np.ndarray:
    """Sample times ``k dt`` on ``[0, t_final)``."""
    return np.arange(round(t_final / DT)) * DT


def scenario(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r"""Fig. 7's command :math:`y_c` (a ±20° square wave of period 5 s from 22 s), disturbance
    :math:`V_d` (eq. 60: :math:`0.7\sin 15.7t` before 22 s, then :math:`0.4\sum\sin\omega_i t`) and
    schedule (linear controller on, adaptive element on) on the grid ``t``."""
    high = math.radians(20.0)
    y_c = np.where(t < 22.0, 0.0, np.where(np.remainder(t - 22.0, 5.0) < 2.5, high, -high))
    late = 0.4 * np.sin(t[:, None] * np.array([1.0, 3.0, 15.7, 27.7])).sum(1)
    V_d = np.where(t < 22.0, 0.7 * np.sin(t * 15.7), late)
    adaptive_on = np.zeros(len(t), dtype=bool)
    for t0, t1 in WINDOWS:
        adaptive_on |= (t >= t0) & (t < t1)
    return y_c, V_d, t >= LINEAR_ON, adaptive_on


def switch_ons(adaptive_on: np.ndarray) -> np.ndarray:
    """The samples at which the adaptive element switches on and the model, compensator and SPR filter
    are realigned; a run starts from rest, so its first sample needs none."""
    on = np.asarray(adaptive_on, dtype=bool)
    out = np.zeros_like(on)
    out[1:] = on[1:] & ~on[:-1]
    return out


def segments(linear_on: np.ndarray, adaptive_on: np.ndarray, every: int) -> tuple[tuple[int, int, bool, bool], ...]:
    """The runs ``(k0, k1, linear, adaptive)`` of samples in one mode of the schedule, whole groups of ``every``."""
    mode = 2 * np.asarray(linear_on, int) + np.asarray(adaptive_on, int)
    bounds = [0, *(np.flatnonzero(np.diff(mode)) + 1).tolist(), len(mode)]
    if any(b % every for b in bounds[1:-1]):
        raise ValueError(f"record_every={every}: the schedule switches within a group of samples")
    return tuple((k0, k1, bool(mode[k0] & 2), bool(mode[k0] & 1)) for k0, k1 in itertools.pairwise(bounds))


def realign(s: dict, xp) -> dict:
    """The batch state ``s`` (dict of (B, ...) arrays of the array module ``xp``: torch, jax.numpy) at a switch-on
    of the adaptive element: the model at rest with output y, the compensator and the SPR filter at rest."""
    y = s["x"][:, I_Y]
    return {**s, "x_m": xp.stack([y, xp.zeros_like(y)], 1), "x_dc": xp.zeros_like(s["x_dc"]),
            "x_ad": xp.zeros_like(s["x_ad"]), "z_f": xp.zeros_like(s["z_f"])}


def sigma_mod_coefficients(gamma, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
    r"""``(a, c)`` (B,) of σ-modification (31) sampled exactly with :math:`\tilde y_{ad}\rho_f` held:
    :math:`\hat W^+ = a\hat W - c\,\tilde y_{ad}\rho_f`, :math:`a = e^{-\Gamma\sigma dt}`, :math:`c = (1-a)/\sigma`."""
    rate = np.atleast_1d(np.asarray(gamma, dtype=np.float64)) * SIGMA * DT
    return np.exp(-rate).astype(dtype), (-np.expm1(-rate) / SIGMA).astype(dtype)


def gains(batch: int) -> np.ndarray:
    """Γ of each member as ``bench_loop.py --vary gamma`` spreads them: 50 to 150, evenly."""
    return 50.0 + 100.0 * np.arange(batch) / max(batch - 1, 1)


def fig7(prepare: Prepare, t_final: float = T_FINAL, dtype=np.float64, gamma=GAMMA) -> dict[str, np.ndarray]:
    """The fig7 experiment over ``[0, t_final)`` by a peer: every sample of :data:`SIGNALS`, each (B, T), and ``t``."""
    t = grid(t_final)
    sig = prepare(sampled_blocks(dtype), gamma, *scenario(t))()
    sig["t"] = t
    return sig


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return round(int(f.read().split()[1]) * resource.getpagesize() / 2**20, 1)


def measure(peer: str, prepare: Prepare, batch: int, steps: int, t0: float, dtype: str, repeat: int,
            record_every: int, threads: int) -> dict:
    """Loop time of ``steps`` samples of fig7 from ``t0``, from rest (as ``bench_loop.py --t0``): the
    median of ``repeat`` runs, compilation excluded (``compile_s``). ``rss_setup_mb`` is the memory
    held before the timed runs, ``peak_rss_mb`` the process's peak."""
    k0 = round(t0 / DT)
    t = grid()[k0:k0 + steps]
    blocks, signals = sampled_blocks(np.dtype(dtype)), scenario(t)
    start = time.perf_counter()
    run = prepare(blocks, gains(batch), *signals, record_every=record_every, threads=threads)
    compile_s = time.perf_counter() - start
    rss_setup = _rss_mb()
    walls = []
    for _ in range(repeat):
        start = time.perf_counter()
        run()
        walls.append(time.perf_counter() - start)
    loop_s = statistics.median(walls)
    return {"peer": peer, "batch": batch, "dtype": dtype, "steps": len(t), "t0": t0, "record_every": record_every,
            "threads": threads, "loop_s": round(loop_s, 4), "loop_s_all": [round(w, 4) for w in walls],
            "config_steps_per_s": round(batch * len(t) / loop_s), "compile_s": round(compile_s, 3),
            "rss_setup_mb": rss_setup,
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}


def main(peer: str, prepare: Prepare, doc: str, threaded: bool = True) -> None:
    """The CLI of a peer: one JSON line per measurement (:func:`measure`); ``threaded``: the peer takes
    ``--threads`` (else ``threads`` is null)."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--t0", type=float, default=14.0, help="start at this time of fig7 (14: adaptive on)")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--record-every", type=int, default=10, help="record every n-th sample (bench_loop.py's 10)")
    if threaded:
        parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--fig7", action="store_true", help="one full 45 s fig7 run, one member, every sample recorded")
    args = parser.parse_args()
    threads = args.threads if threaded else None
    if args.fig7:
        line = {"bench": "fig7", **measure(peer, prepare, 1, round(T_FINAL / DT), 0.0, args.dtype, args.repeat, 1,
                                           threads)}
    else:
        line = {"bench": "loop", **measure(peer, prepare, args.batch, args.steps, args.t0, args.dtype, args.repeat,
                                           args.record_every, threads)}
    print(json.dumps(line), flush=True)
