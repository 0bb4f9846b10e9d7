"""A hand-written JAX peer of nnaug's fig7 loop, for a speed comparison.

    python benchmarks/peers/jax_fig7.py --batch 1024 --steps 8000 --t0 14 --dtype float32
    python benchmarks/peers/jax_fig7.py --fig7              # one full 45 s run of fig7, float64

The blocks are sampled in the untimed set-up (:mod:`fig7_setup`); one sample of one member is a pure
function of its state, written in the paper's order as :mod:`numba_fig7`'s loop: the linear blocks'
outputs, the features (18) (``u`` one sample late), the RBF network (59) and ν_ad, the control, the
plant (53) with friction on the step's velocity, the SPR-filtered regressors in the sampled
σ-modification law (31), then the filter's state; the model, compensator and filter states are
realigned at each switch-on of the adaptive element. ``vmap`` runs it for every member and
``lax.scan`` over the samples under ``jit``; the schedule is the same for every member,
so each run of samples in one mode of the schedule is a scan of its own, with or without the network.
XLA chooses its own threads (``--threads`` does not apply).
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import fig7_setup as setup
from fig7_setup import D_LAG, I_V, I_Y, N_PLANT, N_U, N_Y, RING_U, RING_Y, SIGNALS, segments

jax.config.update("jax_enable_x64", True)  # float64 runs; float32 arrays stay float32

#: one member's state: plant (53), lead (57), model (55), compensator (58), the rings of u and y,
#: the weights and the SPR-filtered regressors
STATE = ("x", "x_lead", "x_m", "x_dc", "x_ad", "ring_u", "ring_y", "W", "z_f")


def _initial(batch: int, dtype) -> dict:
    """Every member at rest: the :data:`STATE` arrays, members first."""
    shapes = {"x": (N_PLANT,), "x_lead": (), "x_m": (2,), "x_dc": (), "x_ad": (), "ring_u": (RING_U,),
              "ring_y": (RING_Y,), "W": (setup.N_CENTRES,), "z_f": (setup.N_CENTRES,)}
    return {name: jnp.zeros((batch, *shapes[name]), dtype) for name in STATE}


def _member_step(p, s, a, c, inp, linear: bool, adaptive: bool):
    """One sample of one member in one mode (linear controller on?, adaptive element on?): its next
    state and its recorded signals (:data:`SIGNALS`). ``inp`` holds the sample's index ``k``, ``y_c`` and ``V_d``."""
    k, zero = inp["k"], jnp.zeros((), s["x"].dtype)
    y = s["x"][I_Y]
    ring_y = s["ring_y"].at[k % RING_Y].set(y)
    e = inp["y_c"] - y
    lead = p.lead
    # open loop: the lead's state at rest, its output zero
    u_lc, x_lead = (lead[2] * s["x_lead"] + lead[3] * e, lead[0] * s["x_lead"] + lead[1] * e) if linear else \
        (zero, s["x_lead"])
    x_m, x_dc, x_ad, W, z_f = s["x_m"], s["x_dc"], s["x_ad"], s["W"], s["z_f"]
    ytilde = x_m[0] - y
    nu_dc = p.comp_dc[2] * x_dc + p.comp_dc[3] * ytilde
    y_ad = p.comp_ad[2] * x_ad + p.comp_ad[3] * ytilde
    if adaptive:
        lags = jnp.arange(N_U) * D_LAG
        eta = jnp.concatenate([jnp.ones(1, y.dtype), x_m * p.inv_scale_xm,
                               s["ring_u"][(k - 1 - lags) % RING_U] * p.inv_scale_u,  # u(k-1-i d): one sample late
                               ring_y[(k - jnp.arange(N_Y) * D_LAG) % RING_Y] * p.inv_scale_y])
        # |eta - c|^2 expanded, so that under vmap the distances are one matrix product for the batch
        dist = (eta * eta).sum() - 2 * (eta @ p.centres_t) + (p.centres_t * p.centres_t).sum(0)
        phi = jnp.exp(-dist * p.inv_two_width)
        nu_ad = (W * phi).sum()  # products and a sum: under vmap, W @ phi is a batch of tiny matrix products
        u = u_lc + p.inv_d_r * nu_dc - p.inv_d_r * nu_ad  # u = u_lc + (nu_dc - nu_ad) / D_r
        W = a * W - (c * y_ad) * z_f  # sigma-modification (31) on the filtered regressors
        z_f = z_f + p.spr_b * (phi - z_f)
    else:
        nu_ad, u = zero, u_lc
    x_free = p.phi @ s["x"] + p.gam_u * u + p.gam_d * inp["V_d"]
    v = x_free[I_V]  # friction on disk 3: it sticks within the static level, else slides against Coulomb
    v_plus = jnp.where(v > p.v_s, v - p.v_c, jnp.where(v < -p.v_s, v + p.v_c, zero))
    state = {"x": x_free + (v_plus - v) * p.gam_f, "x_lead": x_lead,
             "x_m": p.model_a @ x_m + p.model_b * u_lc,  # driven by u_lc: no hedging in fig7
             "x_dc": p.comp_dc[0] * x_dc + p.comp_dc[1] * ytilde, "x_ad": p.comp_ad[0] * x_ad + p.comp_ad[1] * ytilde,
             "ring_u": s["ring_u"].at[k % RING_U].set(u), "ring_y": ring_y, "W": W, "z_f": z_f}
    return state, (y, u, x_m[0], nu_ad, jnp.sqrt((W * W).sum()))


def _scan_mode(p, a, c, s, inputs, linear: bool, adaptive: bool, every: int):
    """Every member over ``inputs`` (groups of ``every`` samples) in one mode; records the first sample of
    each group."""
    step = jax.vmap(partial(_member_step, p, linear=linear, adaptive=adaptive), in_axes=(0, 0, 0, None))

    def group(s, inp):
        s, rec = step(s, a, c, jax.tree.map(lambda v: v[0], inp))
        s, _ = lax.scan(lambda s, i: (step(s, a, c, i)[0], None), s, jax.tree.map(lambda v: v[1:], inp))
        return s, rec
    return lax.scan(group, s, jax.tree.map(lambda v: v.reshape(-1, every), inputs))


@partial(jax.jit, static_argnames=("modes", "every"))
def _run(p, a, c, inputs, modes, every: int):
    """Every member from rest over ``inputs`` (``k``, ``y_c``, ``V_d``; whole groups of ``every``), one scan
    per run of ``modes`` (:func:`segments`)."""
    s, recs = _initial(a.shape[0], a.dtype), []
    for k0, k1, linear, adaptive in modes:
        if adaptive and k0 > 0:
            s = setup.realign(s, jnp)
        s, rec = _scan_mode(p, a, c, s, {name: v[k0:k1] for name, v in inputs.items()}, linear, adaptive, every)
        recs.append(rec)
    return [jnp.concatenate(r) for r in zip(*recs)]


def prepare(blocks: setup.Blocks, gamma, y_c, V_d, linear_on, adaptive_on, record_every: int = 1,
            threads: int | None = None):
    """Compile the loop for these arguments and return the call that runs it from rest for each gain of
    ``gamma`` (B,): every ``record_every``-th sample of each of :data:`SIGNALS`, (B, T_rec)."""
    dtype, every = blocks.phi.dtype, int(record_every)
    pad = -len(y_c) % every  # samples run past the end in the last mode so that the groups are whole; never recorded
    y_c, V_d, linear_on, adaptive_on = (np.pad(np.asarray(v), (0, pad), mode="edge") for v in
                                        (y_c, V_d, linear_on, adaptive_on))
    inputs = {"k": jnp.arange(len(y_c)), "y_c": jnp.asarray(y_c, dtype), "V_d": jnp.asarray(V_d, dtype)}
    args = (jax.tree.map(jnp.asarray, blocks), *(jnp.asarray(v) for v in setup.sigma_mod_coefficients(gamma, dtype)),
            inputs)
    compiled = _run.lower(*args, modes=segments(linear_on, adaptive_on, every), every=every).compile()

    def run() -> dict[str, np.ndarray]:
        rec = jax.block_until_ready(compiled(*args))
        return {name: np.ascontiguousarray(np.asarray(r).T) for name, r in zip(SIGNALS, rec)}
    return run


def fig7(t_final: float = setup.T_FINAL, dtype=np.float64, gamma=setup.GAMMA) -> dict[str, np.ndarray]:
    """The fig7 experiment over ``[0, t_final)``: every sample of :data:`SIGNALS`, each (B, T), and ``t``."""
    return setup.fig7(prepare, t_final, dtype, gamma)


if __name__ == "__main__":
    setup.main("jax", prepare, __doc__, threaded=False)
