"""The augmented loop of Fig. 1: the blocks composed into one sampled system and stepped.

Every linear block is sampled on its own (plant: RK4 or ZOH with its inputs held; controller,
model, compensator, nominal loop: exact ZOH), and python-control's ``interconnect`` folds them
and their interconnection into one sampled system per schedule mode with the three nonlinear
signals left as inputs: the approximator output ``nu_ad``, the friction torque ``f`` and the
actuator deficit ``d = g(u) - u`` (eq. 33). One step is then one matrix product for everything
linear, plus the approximator, the friction law, the actuator, the SPR filter and the update law.
"""


import bisect
import contextlib
import itertools
import logging
import math
import warnings
from dataclasses import dataclass
from typing import Final

import control as ct
import numpy as np
import scipy.linalg
import torch
from torch import nn

from nnaug.approximators import Approximator
from nnaug.features import DelayedIO
from nnaug.linear import ColumnFilter, discretise, nominal_loop, relative_degree
from nnaug.plant import TorsionalPendulum, residual_velocity, residual_velocity_batched
from nnaug.update_laws import SigmaModification

log = logging.getLogger(__name__)

#: inputs of the fused system: the nonlinear signals, then the exogenous ones
INPUTS = ("nu_ad", "f", "deficit", "y_c", "V_d", "unit")
N_NONLINEAR = 3
#: recorded outputs of the fused system, besides the model state ``x_m[i]``; ``u_lin`` is the
#: control without ``nu_ad``
OUTPUTS = ("y", "y_m", "u_prev", "y_ad", "nu_dc", "u_lc", "u_lin", "ytilde", "y_nom", "one")


def _static(D, inputs, outputs, name, dt) -> ct.StateSpace:
    D = np.atleast_2d(np.asarray(D, dtype=float))
    return ct.ss(np.zeros((0, 0)), np.zeros((0, D.shape[1])), np.zeros((D.shape[0], 0)), D, dt,
                 inputs=list(inputs), outputs=list(outputs), name=name)


@dataclass
class Trajectory:
    """Recorded signals, each (B, T) (SI units); ``status`` per member. A diverged member's samples
    from ``t_diverged`` on are NaN."""

    signals: dict[str, np.ndarray]
    status: list[str]
    t_diverged: list[float | None]
    #: snapshots of the adapted parameters every ``weights_every`` samples: times (S,) and, for each
    #: name of ``Approximator.param_names``, the parameter (S, B, ...)
    weight_times: np.ndarray | None = None
    weights: dict[str, np.ndarray] | None = None


class Stepper(nn.Module):
    """The per-sample work of the loop over a run of samples in one schedule mode.

    Written to be compiled by TorchScript (the Python overhead of ~13 small operations a sample
    is most of the cost at small batch); it runs as plain Python when a part is not scriptable.
    The history rows, delay-line slots and weight slots are lists of views, so a step allocates
    nothing but its temporaries; :meth:`bind` hands them over once a run, before the stepper is
    compiled, as converting them costs milliseconds a call.
    """

    friction: Final[bool]
    friction_batched: Final[bool]
    v_c: Final[float]
    v_s: Final[float]
    saturates: Final[bool]
    limit: Final[float]
    inv_D_r: Final[float]
    inputs: list[torch.Tensor]
    nxt: list[torch.Tensor]
    Xv: list[torch.Tensor]
    v: list[torch.Tensor]
    y_ad: list[torch.Tensor]
    u_lin: list[torch.Tensor]
    deficit: list[torch.Tensor]
    sample: list[torch.Tensor]
    slots: list[list[torch.Tensor]]
    line_rows: list[torch.Tensor]
    S: list[torch.Tensor]
    W_hist: list[torch.Tensor]
    snaps: list[list[torch.Tensor]]

    def __init__(self, approximator: Approximator, update_law: nn.Module, spr: ColumnFilter, friction: bool,
                 v_c: np.ndarray, v_s: np.ndarray, limit: float | None, D_r: float):
        super().__init__()
        self.approximator, self.update_law, self.spr = approximator, update_law, spr
        self.friction, self.v_c, self.v_s = friction, float(v_c.flat[0]), float(v_s.flat[0])
        self.friction_batched = v_c.size > 1  # per-member levels
        self.register_buffer("v_c_t", torch.as_tensor(v_c, dtype=torch.float64).reshape(-1, 1))
        self.register_buffer("v_s_t", torch.as_tensor(v_s, dtype=torch.float64).reshape(-1, 1))
        self.saturates, self.limit, self.inv_D_r = limit is not None, float(limit or 0.0), 1.0 / D_r
        self.d, self.n_slots, self.snap_every = 1, 1, 0
        self.release()

    def bind(self, rows: dict[str, list[torch.Tensor]], line, W_hist: list[torch.Tensor],
             snaps: list[list[torch.Tensor]], snap_every: int) -> None:
        """Hand over the views of a run: ``rows`` (history-row views by name), the delay ``line``, the
        weight rows ``W_hist`` and, every ``snap_every`` samples, the parameter snapshot slots ``snaps``."""
        for name, views in rows.items():
            setattr(self, name, views)
        self.slots, self.line_rows, self.S, self.d, self.n_slots = line.slots, line.rows, line.S, line.d, line.n_slots
        self.W_hist, self.snaps, self.snap_every = W_hist, snaps, snap_every

    def release(self) -> None:
        """Drop the views of the last run (and the buffers they keep alive)."""
        for name in ("inputs", "nxt", "Xv", "v", "y_ad", "u_lin", "deficit", "sample", "line_rows", "S",
                     "W_hist"):
            setattr(self, name, [])
        self.slots, self.snaps = [], []

    def apply_friction(self, v: torch.Tensor) -> None:
        """Replace the free velocity ``v`` of the step by the velocity left after friction, which the
        next product adds to the stuck state."""
        if self.friction_batched:
            residual_velocity_batched(v, self.v_c_t, self.v_s_t, out=v)
        elif self.friction:
            residual_velocity(v, self.v_c, self.v_s, out=v)

    def saturate(self, xv: torch.Tensor, u: torch.Tensor, deficit: torch.Tensor, b_d: torch.Tensor) -> None:
        r"""Saturation :math:`\delta = g(u)` (eq. 33) of the control ``u``: record ``deficit = g(u) - u``
        and add its effect."""
        torch.sub(torch.clamp(u, -self.limit, self.limit), u, out=deficit)
        xv.addmm_(deficit, b_d)

    def forward(self, k0: int, n: int, p0: int, adaptive: bool, push_from: int, M: torch.Tensor,
                params: list[torch.Tensor], zf: list[torch.Tensor], b_nu: torch.Tensor,
                b_d: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Samples ``k0 .. k0+n-1`` into history rows ``p0 ..``; returns the new parameters and filter
        states. The samples from ``push_from`` on go into the delay line. The output weights after
        the sample in row ``p`` are written to ``W_hist[p]``, and with ``snap_every`` > 0 parameter
        ``j`` after sample ``k = i snap_every`` to ``snaps[j][i]``.

        ``inputs[p]`` is ``[exogenous inputs | x | v]`` of row ``p``, ``nxt[p]`` the rest of the row, which
        one product with ``M`` gives from ``inputs[p - 1]``.

        The actuator and friction act after ``nu_ad``, friction on the velocity that includes both.
        """
        inputs, nxt, Xv, v, y_ad = self.inputs, self.nxt, self.Xv, self.v, self.y_ad
        u_lin, deficit, sample, slots, line_rows, S = self.u_lin, self.deficit, self.sample, self.slots, \
            self.line_rows, self.S
        W_hist, snaps, snap_every, d, n_slots = self.W_hist, self.snaps, self.snap_every, self.d, self.n_slots
        next_snap = -(-k0 // snap_every) * snap_every if snap_every > 0 else -1
        for i in range(n):
            k, p = k0 + i, p0 + i
            torch.mm(inputs[p - 1], M, out=nxt[p])
            row, slot = k % d, (k // d) % n_slots
            if k >= push_from:
                slots[row][slot].copy_(sample[p])
            if adaptive:
                nu_ad, regressors = self.approximator(torch.mm(line_rows[row], S[slot]), params)
                Xv[p].addmm_(nu_ad, b_nu)
                if self.saturates:
                    self.saturate(Xv[p], torch.sub(u_lin[p], nu_ad, alpha=self.inv_D_r), deficit[p], b_d)
                self.apply_friction(v[p])
                reg_f = self.spr.outputs(zf)
                params = self.update_law.step(params, y_ad[p], reg_f, W_hist[p])
                for j in range(len(zf)):
                    zf[j] = self.spr.step(zf[j], regressors[j])
            else:
                if self.saturates:
                    self.saturate(Xv[p], u_lin[p], deficit[p], b_d)
                self.apply_friction(v[p])
            if k == next_snap:
                for j in range(len(params)):
                    snaps[j][k // snap_every].copy_(params[j])
                next_snap += snap_every
        return params, zf


class AugmentedLoop(nn.Module):
    r"""Linear controller augmented with an adaptive element (Fig. 1).

    .. math::
        u = u_{lc} + D_r^{-1}(\nu_{dc} - \nu_{ad}), \qquad \nu_{ad} = \hat W^T\phi(\eta)

    Parameters
    ----------
    plant : TorsionalPendulum
        True plant (53).
    model : control.StateSpace
        Continuous plant model (5), outputs ``y_m`` and ``x_m[i]``, input ``u_m``.
    controller : control.StateSpace
        Continuous linear controller (7), input ``e``, output ``u_lc``.
    compensator : list of control.StateSpace
        Error compensator (15), input ``ytilde``, outputs ``nu_dc`` and ``y_ad``.
    spr : control.StateSpace
        SPR filter :math:`T^{-1}(s)` (29).
    features : DelayedIO
        Feature builder (18).
    approximator : Approximator
        :math:`\phi(\eta)` and :math:`\nu_{ad}` (19).
    update_law : SigmaModification
        Weight update (31).
    dt : float
        Sample time (s).
    realign : bool
        When the adaptive element switches on, set the model state to its rest state with the
        measured output (:math:`A_m x_m = 0`, :math:`C_m x_m = y`; :math:`[y, 0]` for eq. 55) and
        the compensator and filter states to zero, so that it starts from :math:`\tilde y = 0`.
        While it is off, the model runs driven by :math:`u_{lc}` and the weights are frozen.
    limit : float or None
        Actuator limit :math:`\delta_0` (V) of the saturation :math:`\delta = g(u)` (eq. 33);
        ``None``: no limit. The limit is in software, so :math:`\hat g = g`.
    hedge : bool
        Control hedging (eqs. 36-37): feed :math:`u_h = u - \hat g(u)` into the plant model.
    """

    def __init__(self, plant: TorsionalPendulum, model: ct.StateSpace, controller: ct.StateSpace,
                 compensator: list[ct.StateSpace], spr: ct.StateSpace, features: DelayedIO,
                 approximator: Approximator, update_law: SigmaModification, dt: float, realign: bool = True,
                 limit: float | None = None, hedge: bool = False):
        super().__init__()
        self.plant, self.features, self.approximator, self.update_law = plant, features, approximator, update_law
        self.dt, self.realign = float(dt), bool(realign)
        if limit is not None and not limit > 0:
            raise ValueError(f"actuator.limit={limit}: must be > 0 or null")
        self.limit, self.hedge = limit, bool(hedge)
        self.r, self.D_r = relative_degree(model)
        self.spr = ColumnFilter(discretise(spr, dt))
        blocks = [plant.discrete(dt), discretise(controller, dt), discretise(model, dt),
                  *[discretise(c, dt) for c in compensator], discretise(nominal_loop(model, controller), dt)]
        fused = {(lc, ad): self._fuse(blocks, lc, ad) for lc in (0, 1) for ad in (0, 1)}
        sys = fused[1, 1]
        self.n_x, self.outputs = sys.nstates, list(sys.output_labels)
        i_om = plant.omega_index
        if sys.state_labels[i_om] != f"plant_x[{i_om}]":
            raise AssertionError("the plant's states must lead the fused state")
        # row of the history: [e(k+1) | x(k+1) | v(k+1) | outputs(k) | deficit(k)], e the exogenous
        # inputs (written ahead for each chunk), v the friction-free velocity of disk 3 until the
        # friction law replaces it by the velocity v+ left after friction; the linear part writes 0
        # as deficit
        self.n_e = len(INPUTS) - N_NONLINEAR
        self.x_cols = slice(self.n_e, self.n_e + self.n_x)
        self.columns = {name: self.x_cols.stop + 1 + i for i, name in enumerate(self.outputs)}
        self.columns["u"] = self.n_e + self._state_slice(sys, "delay").start  # u(k) is the delay's next state
        self.width = self.x_cols.stop + 2 + len(self.outputs)
        self.columns["deficit"] = self.width - 1
        # friction: x+ = x_free + f b_f with f = k (v+ - v); the term -k v b_f (full stick) is
        # linear and folded into the matrices as x_free P, leaving v+ b_res, b_res = k b_f: the state
        # stored in the row is the stuck one, and the next product adds v+ b_res from the v column
        g = float(sys.B[i_om, 1])
        self.v_c, self.v_s = plant.coulomb * g, plant.stiction * g
        P, b_res = np.eye(self.n_x), np.zeros((1, self.n_x))
        if plant.has_friction:
            P[i_om] -= sys.B[:, 1] / g
            b_res = sys.B[:, 1:2].T / g
        ext = slice(N_NONLINEAR, None)
        for (lc, ad), s in fused.items():
            stuck = lambda Bt: np.hstack([Bt @ P, Bt[:, i_om:i_om + 1]])  # noqa: E731
            row = lambda xv, out: np.hstack([xv, out, np.zeros((xv.shape[0], 1))])  # noqa: E731
            # [e | x | v+] -> [x+ | v | outputs | 0], x stuck
            from_x = row(stuck(s.A.T), s.C.T)
            self.register_buffer(f"M{lc}{ad}", torch.as_tensor(np.vstack([row(stuck(s.B[:, ext].T), s.D[:, ext].T),
                                                                         from_x, b_res @ from_x])))
        self.register_buffer("b_nu", torch.as_tensor(stuck(sys.B[:, :1].T)))
        self.register_buffer("b_d", torch.as_tensor(stuck(sys.B[:, 2:3].T)))
        self.plant_states, self.plant_output = blocks[0].nstates, blocks[0].C[0]
        # realignment of [x | v+]: the state x + v+ b_res, then x <- x R^T and v+ <- 0
        R = self._realignment(sys, model, [c.name for c in compensator])
        self.register_buffer("R", torch.as_tensor(np.block([[R.T, np.zeros((self.n_x, 1))],
                                                            [b_res @ R.T, np.zeros((1, 1))]])))
        self.features_block = slice(self.x_cols.stop + 1, self.x_cols.stop + 1 + len(features.signals))
        self.stepper = Stepper(approximator, update_law, self.spr, plant.has_friction, self.v_c, self.v_s,
                               limit, self.D_r)
        self.script = True

    @contextlib.contextmanager
    def _bound(self, *views):
        """The stepper with the run's ``views`` bound (:meth:`Stepper.bind`), compiled; released after.

        TorchScript's fuser is off meanwhile: it finds nothing to fuse here, and trying cost ~0.1 s
        on the first run of a process."""
        self.stepper.bind(*views)
        strategy = _set_fusion_strategy([("STATIC", 0), ("DYNAMIC", 0)])
        try:
            yield self._compiled()
        finally:
            _set_fusion_strategy(strategy)
            self.stepper.release()

    def _compiled(self):
        """The stepper compiled by TorchScript, or as it is when ``script`` is off or it does not compile."""
        if not self.script:
            return self.stepper
        try:
            with warnings.catch_warnings():  # deprecated upstream, still the fastest option here (README)
                warnings.simplefilter("ignore", DeprecationWarning)
                return torch.jit.script(self.stepper)
        except Exception as err:  # a user's part that TorchScript cannot compile still runs
            reason = next((line.strip() for line in str(err).splitlines() if line.strip()), type(err).__name__)
            log.warning("running the loop uncompiled: TorchScript failed (%s)", reason)
            return self.stepper

    def _fuse(self, blocks, lc: int, ad: int) -> ct.StateSpace:
        """The sampled loop in schedule mode (linear controller on?, adaptive element on?)."""
        dt = self.dt
        plant, lead, model, *rest = blocks
        if not lc:  # frozen state, zero output
            lead = ct.ss(lead.A, 0 * lead.B, 0 * lead.C, 0 * lead.D, dt, inputs=lead.input_labels,
                         outputs=lead.output_labels, name=lead.name)
        x_m = [n for n in model.output_labels if n.startswith("x_m")]
        syslist = [
            plant, lead, model, *rest,
            ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt, inputs=["u"], outputs=["u_prev"], name="delay"),
            _static([[1.0, -1.0]], ["y_c", "y"], ["e"], "error", dt),
            _static([[1.0, -1.0]], ["y_m", "y"], ["ytilde"], "model_error", dt),
            _static([[1.0, ad / self.D_r, -ad / self.D_r], [1.0, ad / self.D_r, 0.0]],
                    ["u_lc", "nu_dc", "nu_ad"], ["u", "u_lin"], "control", dt),
            _static([[1.0, 1.0]], ["u", "deficit"], ["delta"], "actuator", dt),
            # hedge (36): u_m = u_lc - u_h, u_h = u - g(u) = -deficit
            _static([[1.0, float(self.hedge)]], ["u_lc", "deficit"], ["u_m"], "model_input", dt),
            _static([[1.0]], ["unit"], ["one"], "bias", dt),
        ]
        first = self.features.signals  # handed to the features as one block
        outputs = first + [n for n in (*OUTPUTS, *x_m) if n not in first]
        sys = ct.interconnect(syslist, inplist=list(INPUTS), outlist=outputs, inputs=list(INPUTS),
                              outputs=outputs, dt=dt, check_unused=False)
        if np.any(sys.D[:, :N_NONLINEAR] != 0):
            raise AssertionError("recorded outputs must not feed through from the nonlinear inputs")
        return sys

    @staticmethod
    def _state_slice(sys: ct.StateSpace, block: str) -> slice:
        idx = [i for i, name in enumerate(sys.state_labels) if name.startswith(block + "_")]
        return slice(idx[0], idx[-1] + 1)

    def _realignment(self, sys: ct.StateSpace, model: ct.StateSpace, compensator: list[str]) -> np.ndarray:
        """``R`` with ``x <- x R^T`` putting the model at rest with output y and the compensator at rest."""
        if not self.realign:
            return np.eye(sys.nstates)
        rest = scipy.linalg.null_space(model.A)
        gain = model.C[0] @ rest
        if rest.size == 0 or np.allclose(gain, 0):
            raise ValueError("adaptive.realign=true: the plant model has no rest state with nonzero output; "
                             "set adaptive.realign=false")
        x_eq = rest @ gain / (gain @ gain)  # A_m x_eq = 0, C_m x_eq = 1
        R = np.eye(sys.nstates)
        m = self._state_slice(sys, "model")
        R[m] = 0.0
        R[m, :self.plant_states] = np.outer(x_eq, self.plant_output)
        for name in compensator:
            R[self._state_slice(sys, name)] = 0.0
        return R

    @torch.inference_mode()
    def run(self, t: torch.Tensor, y_c: torch.Tensor, V_d: torch.Tensor, linear_on: torch.Tensor,
            adaptive_on: torch.Tensor, batch: int = 1, record_every: int = 1, weights_every: int = 0,
            progress=None, divergence_bound: float = float("inf"), stop=None,
            V_d_gain: torch.Tensor | None = None) -> Trajectory:
        """Simulate the loop over the grid ``t`` (T,) with the exogenous signals given on it.

        ``linear_on`` and ``adaptive_on`` (T,) are the schedule. Returns every ``record_every``-th
        sample of each signal as (B, T_rec) numpy arrays, and with ``weights_every`` > 0 the adapted
        parameters every that many samples. A member diverges at its first sample with a state that
        is not finite or has ``|x| > divergence_bound``; its samples from then on are NaN. The run
        stops early when all have, or after the chunk of samples in which ``stop()`` (if given)
        first returns true.
        ``V_d_gain`` (B,) scales the disturbance of each member.
        """
        dtype, device = self.b_nu.dtype, self.b_nu.device
        T, L, n_w = len(t), 1, self.approximator.n_basis
        # chunk of steps between bookkeeping; its weight history stays under ~32 MB
        C = max(1, min(1000, 2**22 // (batch * n_w)) // record_every) * record_every
        ext = torch.stack([y_c, V_d, torch.ones_like(t)], 1).to(dtype=dtype, device=device).unsqueeze(1)
        if V_d_gain is not None:  # (T, B, n_e): each member's own disturbance
            ext = ext * torch.stack([torch.ones_like(V_d_gain), V_d_gain, torch.ones_like(V_d_gain)], 1).to(ext)
        mode = (linear_on.long() * 2 + adaptive_on.long()).cpu()
        changes = [0, *(torch.nonzero(mode[1:] != mode[:-1]).flatten() + 1).tolist()]  # where the mode changes
        mode = mode.tolist()
        switch_ons = [k for k in changes if mode[k] & 1]
        M = {2 * lc + ad: getattr(self, f"M{lc}{ad}") for lc in (0, 1) for ad in (0, 1)}

        H = torch.zeros(L + C, batch, self.width, dtype=dtype, device=device)
        x_cols, i_v, i_yad, i_u = self.x_cols, self.x_cols.stop, self.columns["y_ad"], self.columns["u_lin"]
        spans = {"inputs": slice(0, i_v + 1), "nxt": slice(x_cols.start, None), "Xv": slice(x_cols.start, i_v + 1),
                 "v": slice(i_v, i_v + 1), "y_ad": slice(i_yad, i_yad + 1),
                 "u_lin": slice(i_u, i_u + 1), "deficit": slice(self.width - 1, None), "sample": self.features_block}
        views = {name: list(H[:, :, span].unbind(0)) for name, span in spans.items()}  # one view a row
        Xv = views["Xv"]
        line = self.features.delay_line(self.dt, batch, dtype, device)
        # weights after sample in history row p live in W_hist[p]; row 0 carries them between chunks
        W_hist = torch.zeros(L + C, batch, n_w, dtype=dtype, device=device)
        W_rows = W_hist.unbind(0)
        params = self.approximator.init_params(batch, dtype, device)
        params[0] = W_rows[0].copy_(params[0])
        _check_approximator(self.approximator, params, torch.zeros(batch, self.features.n_eta, dtype=dtype,
                                                                   device=device))
        names = self.approximator.param_names
        n_snap = -(-T // weights_every) if weights_every else 0
        snap_store = [torch.zeros(n_snap, *p.shape, dtype=dtype, device=device) for p in params]
        snaps = [list(s.unbind(0)) for s in snap_store]
        zf = [self.spr.initial(p) for p in params]
        self.update_law.prepare(self.dt, batch)
        for part in ("approximator", "plant"):
            members = getattr(self, part).members
            if members not in (1, batch):
                raise ValueError(f"{part}: {members} per-member values for a batch of {batch}")
        with self._bound(views, line, W_rows, snaps, weights_every) as stepper:

            n_rec = -(-T // record_every)
            cols = torch.tensor([*range(x_cols.stop + 1, self.width), self.columns["u"]], device=device)
            rec = torch.empty(n_rec, batch, len(cols), dtype=dtype, device=device)
            w_norm = torch.empty(n_rec, batch, dtype=dtype, device=device)
            finite = torch.ones(batch, dtype=torch.bool, device=device)
            t_div: list[float | None] = [None] * batch
            k_div: dict[int, int] = {}

            for k0 in range(0, T, C):
                n = min(C, T - k0)
                H[L - 1:L - 1 + n, :, :self.n_e] = ext[k0:k0 + n]
                for s0, s1 in _segments(changes, k0, k0 + n):
                    m = mode[s0]
                    if m & 1 and self.realign and s0 > 0 and not mode[s0 - 1] & 1:
                        Xv[s0 - k0].copy_(Xv[s0 - k0] @ self.R)
                        for z in zf:
                            z.zero_()
                    push_from = _push_from(switch_ons, s0, line.reach, T) if not m & 1 else s0
                    params, zf = stepper(s0, s1 - s0, L + s0 - k0, bool(m & 1), push_from, M[m], params, zf, self.b_nu,
                                         self.b_d)
                    if not m & 1:  # frozen weights, not written by the stepper: into the rows recorded
                        W_hist[L + s0 - k0 + -s0 % record_every:L + s1 - k0:record_every] = params[0]
                r0, r1 = k0 // record_every, (k0 + n - 1) // record_every + 1
                rec[r0:r1] = H[L:L + n:record_every].index_select(2, cols)
                w_norm[r0:r1] = torch.linalg.vector_norm(W_hist[L:L + n:record_every], dim=2)
                params[0] = W_rows[0].copy_(params[0])
                H[:L] = H[L + n - L:L + n].clone()
                diverged = _first_diverged(H[L:L + n, :, x_cols], finite, divergence_bound)
                if diverged is not None:
                    for b, i in diverged.items():
                        k_div[b], t_div[b] = k0 + i, float(t[k0 + i])
                    finite[list(diverged)] = False
                    if not finite.any():
                        T = k0 + n
                        break
                    # restart the diverged from rest: their samples from the divergence on are
                    # masked, and non-finite members would keep the next chunks off the fast check
                    dead = ~finite
                    H[:L, dead] = 0.0
                    for state in (*params, *zf, line.G):
                        state[dead] = 0.0
                if progress is not None:
                    progress(k0 + n, T)
                if stop is not None and stop():
                    T = k0 + n
                    break
        n_done = -(-T // record_every)
        for b, k in k_div.items():
            rec[-(-k // record_every):, b] = w_norm[-(-k // record_every):, b] = float("nan")
            for store in snap_store:
                store[-(-k // weights_every) if weights_every else 0:, b] = float("nan")
        sig = {name: rec[:n_done, :, i].T.cpu().numpy() for i, name in enumerate([*self.outputs, "deficit", "u"])}
        sig["w_norm"] = w_norm[:n_done].T.cpu().numpy()
        sig["t"] = t[:T:record_every].cpu().numpy()
        sig["y_c"] = y_c[:T:record_every].cpu().numpy()
        on = adaptive_on[:T:record_every].cpu().numpy()
        sig["nu_ad"] = np.where(on, sig["nu_dc"] - self.D_r * (sig["u"] - sig["u_lc"]), 0.0)
        deficit = sig.pop("deficit")
        sig["delta"] = sig["u"] + deficit
        sig["u_h"] = -deficit if self.hedge else np.zeros_like(deficit)
        status = ["ok" if f else "diverged" for f in finite.tolist()]
        if not weights_every:
            return Trajectory(sig, status, t_div)
        n_snap = -(-T // weights_every)
        return Trajectory(sig, status, t_div, t[:T:weights_every].cpu().numpy(),
                          {name: s[:n_snap].cpu().numpy() for name, s in zip(names, snap_store)})


def _check_approximator(approximator: Approximator, params: list[torch.Tensor], eta: torch.Tensor) -> None:
    """Refuse, in one line naming the class, an approximator whose ``param_names`` or outputs for the
    features ``eta`` (B, n_eta) do not fit its parameters ``params``."""
    name, names = type(approximator).__name__, approximator.param_names
    if len(names) != len(params):
        raise ValueError(f"{name}.param_names={names}: needs one name for each of its {len(params)} parameters")
    nu_ad, regressors = approximator(eta, params)
    shapes, wanted = [tuple(r.shape) for r in regressors], [tuple(p.shape) for p in params]
    if tuple(nu_ad.shape) != (eta.shape[0], 1) or shapes != wanted:
        raise ValueError(f"{name}.forward returned nu_ad {tuple(nu_ad.shape)} and regressors {shapes}: "
                         f"needs nu_ad {(eta.shape[0], 1)} and regressors shaped like the parameters, {wanted}")


def _first_diverged(x: torch.Tensor, live: torch.Tensor, bound: float) -> dict[int, int] | None:
    """``{member: first sample}`` of the ``live`` members whose states ``x`` (n, B, n_x) over a chunk
    are not finite or exceed ``bound`` in magnitude somewhere; ``None`` when no state of any member does.

    One global min/max settles the common case, ``None``. The recorded outputs are linear in the
    states and the exogenous inputs, so finite states mean finite outputs.
    """
    lo, hi = (float(v) for v in torch.aminmax(x))
    if math.isfinite(lo) and math.isfinite(hi) and max(-lo, hi) <= bound:
        return None
    bad = (~torch.isfinite(x) | (x.abs() > bound)).any(2) & live
    return {b: int(bad[:, b].nonzero()[0]) for b in bad.any(0).nonzero().flatten().tolist()}


def _set_fusion_strategy(strategy: list[tuple[str, int]]) -> list[tuple[str, int]]:
    """TorchScript's fusion strategy (deprecated upstream with TorchScript); returns the previous one."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return torch.jit.set_fusion_strategy(strategy)


def _push_from(switch_ons: list[int], k: int, reach: int, T: int) -> int:
    """First sample from ``k`` on that the delay line must hold, of ``T``: ``reach`` samples before the
    next of the sorted ``switch_ons`` of the adaptive element (none before them is ever read); ``T``
    if there is none."""
    i = bisect.bisect_right(switch_ons, k)
    return max(k, switch_ons[i] - reach) if i < len(switch_ons) else T


def _segments(changes: list[int], k0: int, k1: int):
    """Maximal runs ``[s0, s1)`` of constant mode within ``[k0, k1)``, given the sorted samples
    ``changes`` at which the mode changes."""
    bounds = [k0, *changes[bisect.bisect_right(changes, k0):bisect.bisect_left(changes, k1)], k1]
    yield from itertools.pairwise(bounds)
