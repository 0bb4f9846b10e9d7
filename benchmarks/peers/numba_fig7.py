"""A hand-written Numba peer of nnaug's fig7 loop, for a speed comparison.

    python benchmarks/peers/numba_fig7.py --batch 1024 --steps 8000 --t0 14 --dtype float32
    python benchmarks/peers/numba_fig7.py --fig7            # one full 45 s run of fig7, float64

The blocks are sampled in the untimed set-up (:mod:`fig7_setup`); then one ``@njit`` loop over the
samples steps the loop of Fig. 1: the linear blocks' outputs, the features (18) (``u`` one sample
late), the RBF network (59) and ν_ad, the sampled σ-modification law (31) on the SPR-filtered
regressors, then the filter's state, and the control and the plant (53) with friction on the step's
velocity. (The update reads nothing the plant's step writes, so this is nnaug's order: ν_ad,
friction, update, filter.) At each switch-on of the adaptive element the model, compensator and
filter states are realigned (the model at rest with output y); while it is off the weights are frozen.

The members of a batch are independent, so the batch is cut into tiles of at most :data:`TILE`
members and each tile runs the whole sample loop on its own, the tiles spread over the threads
(``prange``): no thread waits on another within a run. In a tile the scalar states are
struct-of-arrays with the members as the inner dimension; the network's features, weights, filtered
regressors and basis are one contiguous row per member, the dimension its arithmetic runs along.
"""

import math

import numba
import numpy as np
from numba import njit, prange

import fig7_setup as setup
from fig7_setup import D_LAG, I_V, I_Y, N_CENTRES, N_ETA, N_PLANT, N_U, N_Y, RING_U, RING_Y, SIGNALS

TILE = 64  # most members per tile: a tile's rings and network rows (~0.5 MB in float64) fit a core's 2 MB of L2


@njit(cache=False)
def _tile(p, a, c, y_c, V_d, linear_on, adaptive_on, switch_on, every, out):  # noqa: C901 (one loop, as Numba needs it)
    """Run the members of one tile (σ-modification coefficients ``a``, ``c``) from rest over every
    sample; record every ``every``-th sample into ``out`` (signal, record, member)."""
    m, n, dtype = a.shape[0], y_c.shape[0], y_c.dtype
    zero, one = dtype.type(0), dtype.type(1)
    # struct-of-arrays states, members inner: plant (53), lead (57), model (55), compensator (58)
    x, x_free = np.zeros((N_PLANT, m), dtype), np.zeros((N_PLANT, m), dtype)
    x_lead, x_m = np.zeros(m, dtype), np.zeros((2, m), dtype)
    x_dc, x_ad = np.zeros(m, dtype), np.zeros(m, dtype)
    ring_u, ring_y = np.zeros((RING_U, m), dtype), np.zeros((RING_Y, m), dtype)
    u_lin, y_ad, nu_ad, u = np.zeros(m, dtype), np.zeros(m, dtype), np.zeros(m, dtype), np.zeros(m, dtype)
    # the network, one row per member: features, weights, filtered regressors, basis
    eta, W = np.zeros((m, N_ETA), dtype), np.zeros((m, N_CENTRES), dtype)
    z_f, phi, dist = np.zeros((m, N_CENTRES), dtype), np.zeros((m, N_CENTRES), dtype), np.zeros(N_CENTRES, dtype)
    lead, comp_dc, comp_ad, A_m, B_m = p.lead, p.comp_dc, p.comp_ad, p.model_a, p.model_b
    for k in range(n):
        on, realign, record, r = adaptive_on[k], switch_on[k], k % every == 0, k // every
        for b in range(m):  # the linear blocks' outputs and state steps, the features
            y = x[I_Y, b]
            ring_y[k % RING_Y, b] = y
            if realign:  # the model at rest with output y, the compensator at rest
                x_m[0, b], x_m[1, b], x_dc[b], x_ad[b] = y, zero, zero, zero
            e = y_c[k] - y
            if linear_on[k]:
                u_lc = lead[2] * x_lead[b] + lead[3] * e
                x_lead[b] = lead[0] * x_lead[b] + lead[1] * e
            else:  # open loop: the lead's state at rest, its output zero
                u_lc = zero
            y_m = x_m[0, b]
            ytilde = y_m - y
            nu_dc = comp_dc[2] * x_dc[b] + comp_dc[3] * ytilde
            y_ad[b] = comp_ad[2] * x_ad[b] + comp_ad[3] * ytilde
            if on:
                u_lin[b] = u_lc + p.inv_d_r * nu_dc
                eta[b, 0] = one
                eta[b, 1] = x_m[0, b] * p.inv_scale_xm[0]
                eta[b, 2] = x_m[1, b] * p.inv_scale_xm[1]
                for i in range(N_U):  # u(k-1-i d): u enters one sample late
                    eta[b, 3 + i] = ring_u[(k - 1 - i * D_LAG) % RING_U, b] * p.inv_scale_u
                for i in range(N_Y):
                    eta[b, 3 + N_U + i] = ring_y[(k - i * D_LAG) % RING_Y, b] * p.inv_scale_y
            else:
                u_lin[b] = u_lc
            xm0, xm1 = x_m[0, b], x_m[1, b]
            x_m[0, b] = A_m[0, 0] * xm0 + A_m[0, 1] * xm1 + B_m[0] * u_lc  # driven by u_lc: no hedging in fig7
            x_m[1, b] = A_m[1, 0] * xm0 + A_m[1, 1] * xm1 + B_m[1] * u_lc
            x_dc[b] = comp_dc[0] * x_dc[b] + comp_dc[1] * ytilde
            x_ad[b] = comp_ad[0] * x_ad[b] + comp_ad[1] * ytilde
            if record:
                out[0, r, b], out[2, r, b] = y, y_m
        if on:
            for b in range(m):  # the network (59) and the update law (31), along the centres
                if realign:
                    z_f[b, :] = zero
                dist[:] = zero
                for j in range(N_ETA):
                    e_j = eta[b, j]
                    for i in range(N_CENTRES):
                        diff = e_j - p.centres_t[j, i]
                        dist[i] += diff * diff
                nu = zero
                for i in range(N_CENTRES):
                    phi[b, i] = math.exp(-dist[i] * p.inv_two_width)
                    nu += W[b, i] * phi[b, i]
                nu_ad[b] = nu
                cy = c[b] * y_ad[b]
                for i in range(N_CENTRES):  # W+ = a W - c y_ad rho_f, then the filter z_f+ = z_f + b (phi - z_f)
                    W[b, i] = a[b] * W[b, i] - cy * z_f[b, i]
                    z_f[b, i] += p.spr_b * (phi[b, i] - z_f[b, i])
        for b in range(m):  # the control u = u_lc + (nu_dc - nu_ad) / D_r
            u[b] = u_lin[b] - p.inv_d_r * nu_ad[b] if on else u_lin[b]
            ring_u[k % RING_U, b] = u[b]
        for i in range(N_PLANT):  # the plant's step without friction
            for b in range(m):
                acc = p.gam_u[i] * u[b] + p.gam_d[i] * V_d[k]
                for j in range(N_PLANT):
                    acc += p.phi[i, j] * x[j, b]
                x_free[i, b] = acc
        for b in range(m):  # friction on disk 3: it sticks within the static level, else slides against Coulomb
            v = x_free[I_V, b]
            v_plus = v - p.v_c if v > p.v_s else v + p.v_c if v < -p.v_s else zero
            for i in range(N_PLANT):
                x[i, b] = x_free[i, b] + (v_plus - v) * p.gam_f[i]
            if record:
                out[1, r, b], out[3, r, b] = u[b], nu_ad[b] if on else zero
                sq = zero
                for i in range(N_CENTRES):
                    sq += W[b, i] * W[b, i]
                out[4, r, b] = math.sqrt(sq)


@njit(parallel=True, cache=False)
def _run(p, a, c, y_c, V_d, linear_on, adaptive_on, switch_on, every, bounds):
    """Every tile ``[bounds[t], bounds[t+1])`` of members, spread over the threads."""
    n_rec = (y_c.shape[0] + every - 1) // every
    out = np.zeros((len(SIGNALS), n_rec, a.shape[0]), y_c.dtype)
    for t in prange(bounds.shape[0] - 1):
        lo, hi = bounds[t], bounds[t + 1]
        _tile(p, a[lo:hi], c[lo:hi], y_c, V_d, linear_on, adaptive_on, switch_on, every, out[:, :, lo:hi])
    return out


def tiles(batch: int, threads: int) -> np.ndarray:
    """Bounds of the tiles: at least one per thread while there are members, none over :data:`TILE`."""
    n = min(batch, max(threads, -(-batch // TILE)))
    return np.linspace(0, batch, n + 1).round().astype(np.int64)


def prepare(blocks: setup.Blocks, gamma, y_c, V_d, linear_on, adaptive_on, record_every: int = 1,
            threads: int = 2):
    """Compile the loop for ``blocks``' dtype and return the call that runs it from rest over the given
    samples for each gain of ``gamma`` (B,), on ``threads`` threads: every ``record_every``-th sample of
    each of :data:`SIGNALS`, (B, T_rec)."""
    dtype = blocks.phi.dtype
    a, c = setup.sigma_mod_coefficients(gamma, dtype)
    y_c, V_d = np.ascontiguousarray(y_c, dtype=dtype), np.ascontiguousarray(V_d, dtype=dtype)
    linear_on, adaptive_on = np.asarray(linear_on, dtype=np.bool_), np.asarray(adaptive_on, dtype=np.bool_)
    args = (blocks, a, c, y_c, V_d, linear_on, adaptive_on, setup.switch_ons(adaptive_on), int(record_every))
    numba.set_num_threads(threads)
    _run(*(v[:1] if isinstance(v, np.ndarray) else v for v in args), tiles(1, 1))  # compiles for these types

    def run() -> dict[str, np.ndarray]:
        numba.set_num_threads(threads)
        out = _run(*args, tiles(len(a), threads))
        return {name: np.ascontiguousarray(out[i].T) for i, name in enumerate(SIGNALS)}
    return run


def fig7(t_final: float = setup.T_FINAL, dtype=np.float64, gamma=setup.GAMMA) -> dict[str, np.ndarray]:
    """The fig7 experiment over ``[0, t_final)``: every sample of :data:`SIGNALS`, each (B, T), and ``t``."""
    return setup.fig7(prepare, t_final, dtype, gamma)


if __name__ == "__main__":
    setup.main("numba", prepare, __doc__)
