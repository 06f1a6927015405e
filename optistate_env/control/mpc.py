"""Convex model-predictive control of a quadruped trunk (Di Carlo et al., 2018).

Conventions
-----------
* Trunk state ``x`` (12,): ``[θx, θy, θz, rx, ry, rz, ωx, ωy, ωz, vx, vy, vz]``: ZYX Euler
  angles (roll, pitch, yaw), CoM position (world), angular velocity (WORLD frame), linear
  velocity (world).
* Legs FL, FR, RL, RR.  A force vector ``f`` (12,) stacks the four world-frame ground reaction
  forces acting on the robot, leg after leg.
* Horizon step ``k = 0..H-1`` applies ``f_k`` to go from ``x_k`` to ``x_{k+1}``; ``x_ref[k]`` is
  the reference for ``x_{k+1}``; ``contact[k]`` and ``foot_rel_w[k]`` describe step ``k``.

Model: ``θ̇ = Rz(ψ)ᵀ ω`` (small roll/pitch), ``ṙ = v``, ``ω̇ = I_w⁻¹ Σ r_i × f_i`` with
``I_w = Rz I_b Rzᵀ``, ``v̇ = Σ f_i / m + g``.  The yaw of step ``k`` is ``x_ref[k, 2]``.

Discretisation: exact zero-order hold.  The state matrix is nilpotent (``A² = 0``), so the
``expm`` of the augmented matrix ``[[A, B, g], [0, 0, 0]]·dt`` is exactly ``Ad = I + A dt``,
``Bd = (I dt + A dt²/2) B`` (same for gravity); this closed form is used symbolically.

QP, sparse form (cheap data, very sparse KKT; faster than the condensed form, whose dense
120×120 Hessian changes at every tick): ``z = [x_1..x_H, f_0..f_{H-1}]``,
cost ``Σ (x_k − x_ref_k)ᵀ Q (x_k − x_ref_k) + α Σ ‖f_k‖²`` as ``½ zᵀPz + qᵀz``, constraints
``l ≤ Az ≤ u``: 12·H dynamics equality rows, then per step and leg the five rows
``[fz, fx − μ fz, fx + μ fz, fy − μ fz, fy + μ fz]``.  Swing legs keep their rows (so the
pattern of ``A`` never changes): ``l = u = 0`` on rows 1, 2, 4 (i.e. ``f = 0``), rows 3, 5 free.

CasADi compiles one ``casadi.Function`` (flat parameter vector → ``[q, l, u, Ax]``, ``Ax`` the
nonzeros of ``A`` in its fixed CSC order), evaluated zero-copy into numpy buffers; ``P`` is
constant.  OSQP is set up on the first solve, then updated in place and warm started with the
previous solution shifted by one step.  A diagonal Ruiz equilibration is computed once on the
first QP and applied with fixed vectors (OSQP's own scaling would be recomputed on each matrix
update); forces are optimised in units of m·g; OSQP polishing makes the solution accurate along
the flat "internal force" directions (curvature 2α only).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import numbers
import os
import sys
import time
import types
from collections.abc import Iterator
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from optistate_env.conventions import LEG_NAMES  # the one place the leg order is defined

__all__ = [
    "LEG_NAMES",
    "ConvexMPC",
    "MPCConfig",
    "MPCSolution",
    "discrete_dynamics_function",
    "solve_reference_opti",
]

logger = logging.getLogger(__name__)

NX, NU, N_LEGS, _ROWS_PER_LEG = 12, 12, 4, 5
# Di Carlo-like weights; vz is weighted 10 so that standing carries m·g over the whole horizon
# (with a weak vz weight the forces sag towards the end of the horizon, which has no terminal cost)
_DEFAULT_WEIGHTS = (1.0, 1.0, 1.0, 0.0, 0.0, 50.0, 0.0, 0.0, 1.0, 1.0, 1.0, 10.0)
_ACCEPTED_STATUS = ("solved", "solved inaccurate")


def _check_range(name: str, value: object, lo: float, hi: float, lo_open: bool = False) -> None:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        raise ValueError(
            f"MPCConfig.{name} must be in {'(' if lo_open else '['}{lo}, {hi}], got {value!r}"
        )


def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if not isinstance(value, numbers.Integral) or isinstance(value, bool) or not lo <= value <= hi:
        raise ValueError(f"MPCConfig.{name} must be an int in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class MPCConfig:
    """Convex MPC settings (SI units: s, N, m/s²; weights dimensionless).

    state_weights: (12,) diagonal of Q, state order as in the module docstring.
    force_weight: α.  eps_abs/eps_rel/max_iter/check_termination/polish*: OSQP settings.
    accept_prim_res: a 'maximum iterations reached' result is used when its primal residual is
    below this (solver-scaled units); otherwise the solve falls back.
    """

    horizon: int = 10
    dt: float = 0.02
    mu: float = 0.6
    fz_min: float = 1.0
    fz_max: float = 150.0
    gravity: float = 9.81
    state_weights: tuple[float, ...] = _DEFAULT_WEIGHTS
    force_weight: float = 1e-5
    max_iter: int = 400
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    check_termination: int = 5
    polish: bool = True
    polish_refine_iter: int = 3
    warm_start: bool = True
    accept_prim_res: float = 1e-3

    def __post_init__(self) -> None:
        _check_int("horizon", self.horizon, 1, 50)
        _check_range("dt", self.dt, 0.0, 0.2, lo_open=True)
        _check_range("mu", self.mu, 0.0, 10.0, lo_open=True)
        _check_range("fz_min", self.fz_min, 0.0, 1e6)
        _check_range("fz_max", self.fz_max, 0.0, 1e6, lo_open=True)
        if not self.fz_min < self.fz_max:
            msg = f"got fz_min={self.fz_min!r}, fz_max={self.fz_max!r}"
            raise ValueError(f"MPCConfig.fz_min must be < MPCConfig.fz_max, {msg}")
        _check_range("gravity", self.gravity, 0.0, 100.0, lo_open=True)
        w = self.state_weights
        if not isinstance(w, (tuple, list, np.ndarray)) or len(w) != NX:
            raise ValueError(
                f"MPCConfig.state_weights must be a sequence of {NX} floats, got {w!r}"
            )
        for i, wi in enumerate(w):
            _check_range(f"state_weights[{i}]", wi, 0.0, 1e9)
        object.__setattr__(self, "state_weights", tuple(float(wi) for wi in w))
        _check_range("force_weight", self.force_weight, 0.0, 1e3, lo_open=True)
        _check_int("max_iter", self.max_iter, 1, 1_000_000)
        _check_int("check_termination", self.check_termination, 1, 1_000_000)
        _check_int("polish_refine_iter", self.polish_refine_iter, 0, 100)
        _check_range("eps_abs", self.eps_abs, 0.0, 1.0, lo_open=True)
        _check_range("eps_rel", self.eps_rel, 0.0, 1.0)
        _check_range("accept_prim_res", self.accept_prim_res, 0.0, 1e3, lo_open=True)
        for name in ("polish", "warm_start"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"MPCConfig.{name} must be a bool, got {getattr(self, name)!r}")


@dataclass
class MPCSolution:
    """Result of one MPC solve.

    forces: (H, 12) world-frame ground reaction forces on the robot (FL, FR, RL, RR), never NaN.
    states: (H, 12) predicted x_1..x_H (None for a fallback).  contact: (H, 4) plan used.
    build_time_s: QP data evaluation + OSQP update; solve_time_s: OSQP solve (iterations: ADMM
    iterations, all tries).  objective: QP cost without its constant term.  polished: OSQP
    polishing succeeded (solution exact up to round-off rather than up to eps_abs/eps_rel).
    """

    forces: np.ndarray
    states: np.ndarray | None
    status: str
    iterations: int
    solve_time_s: float
    build_time_s: float
    fallback: bool
    objective: float = float("nan")
    contact: np.ndarray = field(default_factory=lambda: np.zeros((0, N_LEGS)))
    polished: bool = False


def _rz(psi: ca.SX) -> ca.SX:
    c, s = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def discrete_dynamics_function(
    mass: float, inertia_body: np.ndarray, dt: float, gravity: float = 9.81
) -> ca.Function:
    """CasADi ``F(x, f, psi, feet) -> x_next``: exact ZOH step of the single-rigid-body model.

    x: (12,) state; f: (12,) world-frame leg forces; psi: yaw used in Rz; feet: (12,) stacked
    foot positions relative to the CoM, world frame (FL, FR, RL, RR).
    """
    x, f = ca.SX.sym("x", NX), ca.SX.sym("f", NU)
    psi, feet = ca.SX.sym("psi"), ca.SX.sym("feet", 3 * N_LEGS)
    rz = _rz(psi)
    iw_inv = rz @ ca.DM(np.linalg.inv(inertia_body)) @ rz.T
    torque, force = ca.SX.zeros(3), ca.SX.zeros(3)
    for i in range(N_LEGS):
        torque += ca.cross(feet[3 * i : 3 * i + 3], f[3 * i : 3 * i + 3])
        force += f[3 * i : 3 * i + 3]
    om_dot = iw_inv @ torque
    acc = force / mass + ca.DM([0.0, 0.0, -gravity])
    th, r, om, v = x[0:3], x[3:6], x[6:9], x[9:12]
    x_next = ca.vertcat(
        th + dt * rz.T @ om + 0.5 * dt**2 * rz.T @ om_dot,
        r + dt * v + 0.5 * dt**2 * acc,
        om + dt * om_dot,
        v + dt * acc,
    )
    return ca.Function("srb_step", [x, f, psi, feet], [x_next], ["x", "f", "psi", "feet"], ["xn"])


class _QPLayout:
    """Symbolic QP construction and the index layout of the flat parameter/output vectors.

    Internally forces are scaled: ``z_int = z / z_scale`` with ``z_scale = m·g`` on forces.
    """

    def __init__(self, step: ca.Function, cfg: MPCConfig, f_scale: float) -> None:
        h = cfg.horizon
        self.h, self.n, self.n_dyn, self.f_scale = h, 2 * NX * h, NX * h, f_scale
        self.m = self.n_dyn + _ROWS_PER_LEG * N_LEGS * h
        # p = [x0 (12), x_ref (12H), feet (12H), contact (4H), mu (1)]
        self.i_xref, self.i_feet = NX, NX + NX * h
        self.i_contact = self.i_feet + 3 * N_LEGS * h
        self.n_p = self.i_contact + N_LEGS * h + 1
        p, z = ca.SX.sym("p", self.n_p), ca.SX.sym("z", self.n)
        mu = p[self.n_p - 1]
        xs = [p[0:NX]] + [z[NX * k : NX * (k + 1)] for k in range(h)]
        nd = self.n_dyn
        fs = [f_scale * z[nd + NU * k : nd + NU * (k + 1)] for k in range(h)]
        rows, lo, hi = [], [], []
        for k in range(h):
            yaw = p[self.i_xref + NX * k + 2]
            feet = p[self.i_feet + 12 * k : self.i_feet + 12 * (k + 1)]
            rows.append(xs[k + 1] - step(xs[k], fs[k], yaw, feet))
        inf = ca.inf
        for k in range(h):
            for i in range(N_LEGS):
                fx, fy, fz = fs[k][3 * i], fs[k][3 * i + 1], fs[k][3 * i + 2]
                st = p[self.i_contact + N_LEGS * k + i] > 0.5
                rows += [fz, fx - mu * fz, fx + mu * fz, fy - mu * fz, fy + mu * fz]
                # swing: fz = 0, fx - μ fz = 0, fy - μ fz = 0 (3 independent rows), others free
                lo_m, lo_p = ca.if_else(st, -inf, 0.0), ca.if_else(st, 0.0, -inf)
                lo += [ca.if_else(st, cfg.fz_min, 0.0), lo_m, lo_p, lo_m, lo_p]
                hi += [ca.if_else(st, cfg.fz_max, 0.0), 0.0, inf, 0.0, inf]
        g = ca.vertcat(*rows)
        a_sym = ca.jacobian(g, z)  # pattern fixed by the symbolic structure
        if ca.depends_on(a_sym, z):  # pragma: no cover - the model must stay affine
            raise RuntimeError("constraint rows are not affine in the decision vector")
        b = -ca.substitute(g, z, ca.DM.zeros(self.n))[:nd]  # dynamics rows: A z = b
        w = np.asarray(cfg.state_weights)
        q_sym = ca.vertcat(-2.0 * ca.repmat(ca.DM(w), h, 1) * p[NX : self.i_feet], ca.DM.zeros(nd))
        out = ca.vertcat(q_sym, b, *lo, b, *hi, a_sym.nz[:])
        self.fn = ca.Function("mpc_qp_data", [p], [out], ["p"], ["qp"])
        colind, row = a_sym.sparsity().get_ccs()
        self.a_indptr, self.a_indices = np.asarray(colind), np.asarray(row)
        self.a_cols = np.repeat(np.arange(self.n), np.diff(self.a_indptr))
        fw = cfg.force_weight * f_scale**2
        self.p_diag = 2.0 * np.concatenate([np.tile(w, h), np.full(NU * h, fw)])
        self.z_scale = np.concatenate([np.ones(nd), np.full(NU * h, f_scale)])

    def split(self, out: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n, m = self.n, self.m
        return out[:n], out[n : n + m], out[n + m : n + 2 * m], out[n + 2 * m :]

    def a_matrix(self, ax: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((ax, self.a_indices, self.a_indptr), shape=(self.m, self.n))


def _ruiz_equilibrate(
    p_diag: np.ndarray, a: sp.csc_matrix, q: np.ndarray, iters: int = 25
) -> tuple[np.ndarray, np.ndarray, float]:
    """OSQP-style Ruiz equilibration of ``[[P, Aᵀ], [A, 0]]`` (P diagonal) and cost scaling.

    Returns ``d`` (n,), ``e`` (m,), ``c``: the solver sees ``c·DPD, c·Dq, EAD, El, Eu``.
    """
    d, e, c = np.ones(a.shape[1]), np.ones(a.shape[0]), 1.0
    a_abs = abs(a).tocsc()

    def inv_sqrt(norm: np.ndarray) -> np.ndarray:
        return 1.0 / np.sqrt(np.where(norm < 1e-4, 1.0, np.minimum(norm, 1e4)))

    for _ in range(iters):
        a_s = sp.diags(e) @ a_abs @ sp.diags(d)
        col = np.maximum(c * d * p_diag * d, a_s.max(axis=0).toarray().ravel())
        d, e = d * inv_sqrt(col), e * inv_sqrt(a_s.max(axis=1).toarray().ravel())
        gamma = max(float(np.mean(c * d * p_diag * d)), float(np.max(np.abs(c * d * q))))
        c = c / min(gamma, 1e4) if gamma >= 1e-4 else c
    return d, e, c


def _check_input(name: str, a: object, shapes: tuple[tuple[int, ...], ...]) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.shape not in shapes:
        raise ValueError(f"{name} must have shape {' or '.join(map(str, shapes))}, got {arr.shape}")
    return arr


class ConvexMPC:
    """Convex MPC with CasADi-built QP data and a persistent, warm-started OSQP solver.

    mass: trunk mass (kg); inertia_body: (3, 3) body-frame inertia about the CoM (kg·m²).
    """

    def __init__(
        self, mass: float, inertia_body: np.ndarray, config: MPCConfig | None = None
    ) -> None:
        ok = isinstance(mass, numbers.Real) and not isinstance(mass, bool)
        if not (ok and math.isfinite(mass) and mass > 0):
            raise ValueError(f"mass must be a finite number > 0, got {mass!r}")
        inertia = np.asarray(inertia_body, dtype=float)
        if inertia.shape != (3, 3) or not np.all(np.isfinite(inertia)):
            raise ValueError(f"inertia_body must be a finite (3, 3) array, got {inertia!r}")
        if not np.allclose(inertia, inertia.T, atol=1e-12) or np.linalg.eigvalsh(inertia)[0] <= 0:
            raise ValueError(f"inertia_body must be symmetric positive definite, got {inertia!r}")
        cfg = MPCConfig() if config is None else config
        if not isinstance(cfg, MPCConfig):
            raise ValueError(f"config must be an MPCConfig, got {type(config).__name__}")
        self.mass, self.inertia_body, self.config = float(mass), inertia, cfg
        self.step_fn = discrete_dynamics_function(self.mass, inertia, cfg.dt, cfg.gravity)
        lay = self._layout = _QPLayout(self.step_fn, cfg, self.mass * cfg.gravity)
        # zero-copy evaluation (a DM -> numpy conversion of the output costs ~150 us)
        self._p, self._out = np.zeros(lay.n_p), np.zeros(lay.fn.nnz_out(0))
        self._fn_buffer, self._fn_trigger = lay.fn.buffer()
        self._fn_buffer.set_arg(0, memoryview(self._p))
        self._fn_buffer.set_res(0, memoryview(self._out))
        h, p = cfg.horizon, self._p
        self._pv_xref = p[NX : lay.i_feet].reshape(h, NX)
        self._pv_feet = p[lay.i_feet : lay.i_contact].reshape(h, N_LEGS, 3)
        self._pv_contact = p[lay.i_contact : -1].reshape(h, N_LEGS)
        self._solver: osqp.OSQP | None = None
        self._fallback_count = 0
        self.reset()

    @property
    def fallback_count(self) -> int:
        """Number of solves since the last reset that returned a fallback plan."""
        return self._fallback_count

    @property
    def solver(self) -> osqp.OSQP | None:
        """The persistent OSQP instance (None before the first solve)."""
        return self._solver

    def reset(self) -> None:
        """Forget the previous plan, the warm start and the fallback count (e.g. at an episode
        reset): OSQP is set up afresh at the next solve, so a reset MPC solves exactly like a
        new one (OSQP would otherwise warm start from its last iterate and adapted ρ)."""
        self._solver = None
        self._fallback_count = 0
        self._z_prev: np.ndarray | None = None
        self._y_prev: np.ndarray | None = None
        self._prev_plan: MPCSolution | None = None

    def _load(self, x0: object, x_ref: object, feet: object, contact: object, mu: object) -> float:
        """Validate the inputs and write them into the parameter buffer; returns μ."""
        h = self.config.horizon
        x0a = _check_input("x0", x0, ((NX,),))
        xr = _check_input("x_ref", x_ref, ((h, NX), (NX,)))
        fr = _check_input("foot_rel_w", feet, ((h, N_LEGS, 3), (N_LEGS, 3)))
        c = _check_input("contact", contact, ((h, N_LEGS), (N_LEGS,)))
        mu_v = self.config.mu if mu is None else mu
        if not isinstance(mu_v, numbers.Real) or not (math.isfinite(mu_v) and mu_v > 0):
            raise ValueError(f"mu must be a finite number > 0, got {mu_v!r}")
        self._p[:NX], self._pv_xref[:], self._pv_feet[:], self._pv_contact[:] = x0a, xr, fr, c
        self._p[-1] = mu_v
        if not np.isfinite(self._p).all():
            named = (("x0", x0a), ("x_ref", xr), ("foot_rel_w", fr), ("contact", c))
            bad = [n for n, a in named if not np.isfinite(a).all()]
            raise ValueError(f"non-finite values in {', '.join(bad)}")
        if not ((c == 0.0) | (c == 1.0)).all():
            raise ValueError("contact must contain only 0/1 values")
        return float(mu_v)

    def build_qp(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        foot_rel_w: np.ndarray,
        contact: np.ndarray,
        mu: float | None = None,
    ) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, np.ndarray]:
        """QP ``min ½ zᵀPz + qᵀz s.t. l ≤ Az ≤ u``, ``z = [x_1..x_H, f_0..f_{H-1}]`` in SI units.

        Arguments as in :meth:`solve`.  Returns P (24H, 24H) diagonal CSC, q (24H,), A (32H, 24H)
        CSC (fixed pattern), l, u (32H,) (±inf where unbounded).
        """
        self._load(x0, x_ref, foot_rel_w, contact, mu)
        self._fn_trigger()
        lay = self._layout
        q, lo, hi, ax = (v.copy() for v in lay.split(self._out))
        d_inv = sp.diags(1.0 / lay.z_scale, format="csc")
        a_mat = (lay.a_matrix(ax) @ d_inv).tocsc()
        a_mat.sort_indices()
        return sp.diags(lay.p_diag / lay.z_scale**2, format="csc"), q / lay.z_scale, a_mat, lo, hi

    def solve(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        foot_rel_w: np.ndarray,
        contact: np.ndarray,
        mu: float | None = None,
    ) -> MPCSolution:
        """Solve the MPC QP.

        x0: (12,) current state; x_ref: (H, 12) (or (12,), repeated) reference for x_1..x_H;
        foot_rel_w: (H, 4, 3) or (4, 3) foot positions relative to the CoM, world frame;
        contact: (H, 4) or (4,) stance flags in {0, 1}; mu: friction override (default config).
        Raises ValueError for wrong shapes or non-finite inputs.  A solver failure does not
        raise: a fallback plan is returned (``fallback=True``).
        """
        return self._solve_loaded(self._load(x0, x_ref, foot_rel_w, contact, mu))

    def solve_safe(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        foot_rel_w: np.ndarray,
        contact: np.ndarray,
        mu: float | None = None,
    ) -> MPCSolution:
        """Like :meth:`solve` but never raises: invalid inputs or errors give a fallback plan."""
        try:
            mu_v = self._load(x0, x_ref, foot_rel_w, contact, mu)
        except (ValueError, TypeError) as exc:
            return self._fallback(self._contact_or_none(contact), f"invalid input: {exc}")
        try:
            return self._solve_loaded(mu_v)
        except Exception as exc:
            logger.warning("MPC solve failed unexpectedly: %s", exc)
            return self._fallback(self._pv_contact.copy(), f"error: {exc}")

    def _contact_or_none(self, contact: object) -> np.ndarray | None:
        try:
            c = np.broadcast_to(np.asarray(contact, dtype=float), (self.config.horizon, N_LEGS))
        except (ValueError, TypeError):
            return None
        return c.copy() if ((c == 0.0) | (c == 1.0)).all() else None

    def _solve_loaded(self, mu: float) -> MPCSolution:
        cfg, lay = self.config, self._layout
        t0 = time.perf_counter()
        self._fn_trigger()
        q, lo, hi, ax = lay.split(self._out)
        c = self._pv_contact.copy()
        try:
            if self._solver is None:
                self._setup(q, lo, hi, ax)
            else:
                self._update(q, lo, hi, ax)
                if cfg.warm_start and self._z_prev is not None:
                    self._solver.warm_start(x=self._z_prev, y=self._y_prev)
        except ValueError as exc:
            return self._fallback(c, f"setup/update error: {exc}", time.perf_counter() - t0)
        t1 = time.perf_counter()
        res = self._run_solver()
        iters = int(res.info.iter)
        if cfg.polish and res.info.status == "solved" and res.info.status_polish != 1:
            res, iters = self._retry_polish(res, iters)
        t2 = time.perf_counter()
        info, status = res.info, str(res.info.status)
        ok = status in _ACCEPTED_STATUS or (
            status == "maximum iterations reached" and info.prim_res <= cfg.accept_prim_res
        )
        if not (ok and res.x is not None and np.isfinite(res.x).all()):
            self._z_prev = self._y_prev = None  # and do not warm start from a bad iterate:
            self._solver.warm_start(x=np.zeros(lay.n), y=np.zeros(lay.m))
            return self._fallback(c, status, t1 - t0, t2 - t1)
        z = self._d * lay.z_scale * res.x  # undo equilibration and force scaling
        h, nd = cfg.horizon, lay.n_dyn
        forces = z[nd:].reshape(h, NU)
        forces[np.repeat(c, 3, axis=1) == 0.0] = 0.0
        self._store_warm_start(res.x, res.y)
        sol = MPCSolution(
            forces, z[:nd].reshape(h, NX), status, iters, t2 - t1, t1 - t0, False,
            float(info.obj_val) / self._c, c, info.status_polish == 1,
        )  # fmt: skip
        self._prev_plan = sol
        return sol

    def _update(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, ax: np.ndarray) -> None:
        """New QP data into the persistent solver (the matrix only when it changed)."""
        ext, inf = self._ext, self._osqp_inf
        q_s, lo_s, hi_s = self._q_scale * q, self._e * lo, self._e * hi
        new_ax = None
        if not np.array_equal(ax, self._last_ax):
            self._last_ax[:] = ax
            new_ax = self._ax_scale * ax
        if ext is None:
            kw = {"q": q_s, "l": lo_s, "u": hi_s} | ({} if new_ax is None else {"Ax": new_ax})
            self._solver.update(**kw)
            return
        # what osqp.OSQP.update does, without its per-call constant lookups (~50 µs)
        np.maximum(lo_s, -inf, out=lo_s)
        np.minimum(hi_s, inf, out=hi_s)
        ext.update_data_vec(q=q_s, l=lo_s, u=hi_s)
        if new_ax is not None:
            ext.update_data_mat(P_x=None, P_i=None, A_x=new_ax, A_i=None)

    def _run_solver(self) -> object:
        """Solve; the result has ``x``, ``y`` and ``info`` as ``osqp.OSQP.solve`` returns them."""
        ext = self._ext
        if ext is None:
            return self._solver.solve(raise_error=False)
        ext.solve()  # osqp.OSQP.solve without building an info namespace each call (~40 µs)
        sol = ext.solution
        return types.SimpleNamespace(x=sol.x, y=sol.y, info=ext.info)

    def _retry_polish(self, res: object, iters: int) -> tuple[object, int]:
        """Polishing failed (wrong active set): continue ADMM, warm, with tighter tolerances."""
        cfg, solver = self.config, self._solver
        try:
            for factor in (10.0, 100.0):
                solver.update_settings(eps_abs=cfg.eps_abs / factor, eps_rel=cfg.eps_rel / factor)
                res = self._run_solver()
                iters += int(res.info.iter)
                if res.info.status != "solved" or res.info.status_polish == 1:
                    break
        finally:
            solver.update_settings(eps_abs=cfg.eps_abs, eps_rel=cfg.eps_rel)
        return res, iters

    def _setup(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, ax: np.ndarray) -> None:
        """First solve: equilibrate once (Ruiz) on this data, set OSQP up with scaling off."""
        cfg, lay = self.config, self._layout
        d, e, c = _ruiz_equilibrate(lay.p_diag, lay.a_matrix(ax.copy()), q)
        self._d, self._e, self._c = d, e, c
        self._ax_scale, self._q_scale = e[lay.a_indices] * d[lay.a_cols], c * d
        solver = osqp.OSQP()
        solver.setup(
            sp.diags(c * d * lay.p_diag * d, format="csc"), self._q_scale * q,
            lay.a_matrix(self._ax_scale * ax), e * lo, e * hi, verbose=False, scaling=0,
            eps_abs=cfg.eps_abs, eps_rel=cfg.eps_rel, max_iter=cfg.max_iter,
            check_termination=cfg.check_termination, polishing=cfg.polish,
            polish_refine_iter=cfg.polish_refine_iter, warm_starting=cfg.warm_start,
        )  # fmt: skip
        self._solver, self._last_ax = solver, ax.copy()
        # osqp >= 1.0 keeps its compiled solver in ``_solver``; its Python wrapper's update and
        # solve cost ~90 µs a call on top of the C work, so the hot path calls it directly
        # (and falls back to the public API where the attribute or its methods are missing)
        ext = getattr(solver, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "solve", "solution", "info")
        self._ext = ext if ext is not None and all(hasattr(ext, a) for a in needed) else None
        self._osqp_inf = float(solver.constant("OSQP_INFTY"))

    def _store_warm_start(self, z: np.ndarray, y: np.ndarray) -> None:
        """Keep the (solver-scaled) primal/dual solution shifted by one step."""
        h, nd = self.config.horizon, self._layout.n_dyn
        zs, ys = z.copy(), y.copy()
        nrow = _ROWS_PER_LEG * N_LEGS
        for blk in (zs[:nd].reshape(h, NX), zs[nd:].reshape(h, NU),
                    ys[:nd].reshape(h, NX), ys[nd:].reshape(h, nrow)):  # fmt: skip
            blk[:-1] = blk[1:].copy()
        self._z_prev, self._y_prev = zs, ys

    def static_forces(self, contact: np.ndarray) -> np.ndarray:
        """(K, 12) plan for a (K, 4) contact plan: m·g split equally over stance legs, vertical."""
        c = np.asarray(contact, dtype=float)
        n_st = c.sum(axis=1, keepdims=True)
        fz = np.divide(
            self.mass * self.config.gravity, n_st, out=np.zeros_like(n_st), where=n_st > 0
        )
        f = np.zeros((c.shape[0], N_LEGS, 3))
        f[:, :, 2] = c * fz
        return f.reshape(c.shape[0], NU)

    def _fallback(
        self, contact: np.ndarray | None, status: str, build_s: float = 0.0, solve_s: float = 0.0
    ) -> MPCSolution:
        """Previous plan shifted by one step if compatible, else the static force split.

        The shifted previous plan covers steps 0..H-2 and is used when every leg in stance there
        under the new contact plan was in stance under the shifted old one; legs now in swing get
        zero force and step H-1 gets the static split.  Without a usable contact plan the old
        plan is shifted as is (or, without one, all legs are taken as stance).
        """
        self._fallback_count += 1
        h, prev, forces = self.config.horizon, self._prev_plan, None
        if prev is not None:
            c_old = np.vstack([prev.contact[1:], prev.contact[-1:]])
            c_new = c_old if contact is None else np.asarray(contact, dtype=float)
            if np.all(c_old[:-1] >= c_new[:-1]):
                forces = np.vstack([prev.forces[1:], self.static_forces(c_new[-1:])])
                forces[np.repeat(c_new, 3, axis=1) == 0.0] = 0.0
                contact = c_new
        if forces is None:
            contact = np.ones((h, N_LEGS)) if contact is None else np.asarray(contact, float)
            forces = self.static_forces(contact)
        forces = np.nan_to_num(forces, nan=0.0, posinf=0.0, neginf=0.0)
        logger.debug("MPC fallback (%s), count=%d", status, self._fallback_count)
        sol = MPCSolution(forces, None, status, 0, solve_s, build_s, True, contact=contact)
        self._prev_plan = sol
        return sol


@contextlib.contextmanager
def _quiet_c_stdout() -> Iterator[None]:
    """Silence C-level stdout (qpOASES prints a banner for every instance)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    try:
        flush_c = ctypes.CDLL(None).fflush
    except (OSError, AttributeError):  # pragma: no cover - no C runtime to flush
        flush_c = None
    sys.stdout.flush()
    saved, devnull = os.dup(fd), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        if flush_c is not None:
            flush_c(None)
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def solve_reference_opti(
    mpc: ConvexMPC,
    x0: np.ndarray,
    x_ref: np.ndarray,
    foot_rel_w: np.ndarray,
    contact: np.ndarray,
    mu: float | None = None,
) -> np.ndarray:
    """Solve the same MPC problem as ``mpc.solve`` the research-code way; returns (H, 12) forces.

    A ``casadi.Opti('conic')`` problem is rebuilt from scratch on every call: forces are the
    decision variables, states are rolled out symbolically with ``mpc.step_fn`` (condensed form,
    as in Di Carlo et al.), friction/normal-force bounds are added for stance legs only and swing
    forces are fixed to zero.  Solved with the ``qpoases`` conic plugin (available in this
    CasADi 3.8.2 build).  Same optimum as the OSQP QP.  Arguments as in :meth:`ConvexMPC.solve`.
    """
    mu_v = mpc._load(x0, x_ref, foot_rel_w, contact, mu)  # validated, broadcast copies:
    x0a, xr, feet, c = (
        a.copy() for a in (mpc._p[:NX], mpc._pv_xref, mpc._pv_feet, mpc._pv_contact)
    )
    cfg = mpc.config
    h, w = cfg.horizon, ca.DM(cfg.state_weights)
    opti = ca.Opti("conic")
    fs = opti.variable(NU, h)
    x, cost = ca.DM(x0a), 0
    for k in range(h):
        x = mpc.step_fn(x, fs[:, k], xr[k, 2], feet[k].ravel())
        err = x - ca.DM(xr[k])
        cost += ca.dot(w * err, err) + cfg.force_weight * ca.sumsqr(fs[:, k])
        for i in range(N_LEGS):
            fx, fy, fz = fs[3 * i, k], fs[3 * i + 1, k], fs[3 * i + 2, k]
            if c[k, i] > 0.5:
                opti.subject_to(opti.bounded(cfg.fz_min, fz, cfg.fz_max))
                opti.subject_to(opti.bounded(-mu_v * fz, fx, mu_v * fz))
                opti.subject_to(opti.bounded(-mu_v * fz, fy, mu_v * fz))
            else:
                opti.subject_to(fs[3 * i : 3 * i + 3, k] == 0)
    opti.minimize(cost)
    opti.solver("qpoases", {"printLevel": "none", "error_on_fail": True}, {})
    with _quiet_c_stdout():
        sol = opti.solve()
    return np.asarray(sol.value(fs)).reshape(NU, h).T.copy()
