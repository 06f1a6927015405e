"""Tests of the convex MPC (optistate_env.control.mpc)."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from optistate_env.control.gait import GaitScheduler
from optistate_env.control.mpc import ConvexMPC, MPCConfig, solve_reference_opti

MASS = 12.7
INERTIA = np.diag([0.017, 0.063, 0.072])
FEET = np.array([[0.19, 0.13, -0.28], [0.19, -0.13, -0.28], [-0.19, 0.13, -0.28],
                 [-0.19, -0.13, -0.28]])  # fmt: skip
WEIGHT = MASS * 9.81
H = 10
DT = 0.02  # MPCConfig's default step


def trot_contact(t: int, h: int = H) -> np.ndarray:
    """(h, 4) trot plan (control/gait.py's trot) of the steps from MPC step ``t`` on."""
    return GaitScheduler("trot").plan(t * DT, h, DT)


def scenario(
    rng: np.random.Generator, t: int, h: int = H, dt: float = 0.02, yaw: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random trotting state around standing height, per-step feet, trot contact plan."""
    yaw = rng.uniform(-math.pi, math.pi) if yaw is None else yaw
    x0 = np.zeros(12)
    x0[2], x0[5], x0[9] = yaw, 0.28, 0.3
    x0 += rng.normal(0.0, 1.0, 12) * np.repeat([0.03, 0.01, 0.2, 0.1], 3)
    x_ref = np.tile(np.array([0, 0, yaw, 0, 0, 0.28, 0, 0, 0.2, 0.3, 0, 0], float), (h, 1))
    x_ref[:, 2] += 0.2 * dt * np.arange(1, h + 1)
    x_ref[:, 3] = x0[3] + 0.3 * dt * np.arange(1, h + 1)
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    feet = (FEET + rng.normal(0.0, 0.02, (4, 3))) @ rz.T
    feet_h = np.repeat(feet[None], h, axis=0)
    feet_h[:, :, 0] -= 0.3 * dt * np.arange(h)[:, None]
    return x0, x_ref, feet_h, trot_contact(t, h)


def standing() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    x0 = np.zeros(12)
    x0[5] = 0.28
    return x0, np.tile(x0, (H, 1)), FEET.copy(), np.ones((H, 4))


@pytest.fixture(scope="module")
def mpc() -> ConvexMPC:
    return ConvexMPC(MASS, INERTIA)


def independent_qp_solve(p, q, a, lo, hi) -> np.ndarray:
    """Solve the QP data with ProxQP through CasADi (not OSQP, not qpOASES)."""
    pd, ad = ca.DM(p), ca.DM(a)
    opts = {"proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0, "max_iter": 10_000}}
    solver = ca.conic("indep", "proxqp", {"h": pd.sparsity(), "a": ad.sparsity()}, opts)
    lo = np.where(np.isinf(lo), -1e20, lo)
    hi = np.where(np.isinf(hi), 1e20, hi)
    return np.asarray(solver(h=pd, g=q, a=ad, lba=lo, uba=hi)["x"]).ravel()


def expm_dynamics(
    mass: float, inertia: np.ndarray, dt: float, yaw: float, feet: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Independent ZOH discretisation: expm of the augmented continuous-time matrix."""
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    iw_inv = np.linalg.inv(rz @ inertia @ rz.T)
    a = np.zeros((12, 12))
    a[0:3, 6:9] = rz.T
    a[3:6, 9:12] = np.eye(3)
    b = np.zeros((12, 12))
    for i, r in enumerate(feet):
        skew = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
        b[6:9, 3 * i : 3 * i + 3] = iw_inv @ skew
        b[9:12, 3 * i : 3 * i + 3] = np.eye(3) / mass
    g = np.zeros(12)
    g[11] = -9.81
    m = np.zeros((25, 25))
    m[:12, :12], m[:12, 12:24], m[:12, 24] = a, b, g
    e = scipy.linalg.expm(m * dt)
    return e[:12, :12], e[:12, 12:24], e[:12, 24]


def check_constraints(forces: np.ndarray, contact: np.ndarray, cfg: MPCConfig, mu: float) -> None:
    f = forces.reshape(-1, 4, 3)
    tol = 1e-3 * WEIGHT
    stance = contact > 0.5
    assert np.all(f[~stance] == 0.0)
    fx, fy, fz = f[..., 0][stance], f[..., 1][stance], f[..., 2][stance]
    assert np.all(fz >= cfg.fz_min - tol) and np.all(fz <= cfg.fz_max + tol)
    assert np.all(np.abs(fx) <= mu * fz + tol)
    assert np.all(np.abs(fy) <= mu * fz + tol)


# --------------------------------------------------------------------------- correctness
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_solution_satisfies_constraints(mpc: ConvexMPC, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for t in range(0, 10, 3):
        x0, x_ref, feet, contact = scenario(rng, t)
        sol = mpc.solve(x0, x_ref, feet, contact)
        assert not sol.fallback and sol.status == "solved"
        assert sol.forces.shape == (H, 12) and np.isfinite(sol.forces).all()
        check_constraints(sol.forces, contact, mpc.config, mpc.config.mu)
        # the friction cone is active somewhere in this aggressive scenario or not: either way
        # the stance legs must carry the robot on average
        assert sol.forces.reshape(H, 4, 3)[:, :, 2].sum(axis=1).mean() > 0.5 * WEIGHT


def test_mu_override_updates_in_place(mpc: ConvexMPC) -> None:
    rng = np.random.default_rng(7)
    x0, x_ref, feet, contact = scenario(rng, 2)
    mpc.solve(x0, x_ref, feet, contact)
    solver = mpc.solver
    sol = mpc.solve(x0, x_ref, feet, contact, mu=0.05)
    assert mpc.solver is solver and not sol.fallback
    check_constraints(sol.forces, contact, mpc.config, 0.05)
    p, q, a, lo, hi = mpc.build_qp(x0, x_ref, feet, contact, mu=0.05)
    z = independent_qp_solve(p, q, a, lo, hi)
    np.testing.assert_allclose(sol.forces, z[12 * H :].reshape(H, 12), atol=1e-3 * WEIGHT)


@pytest.mark.parametrize("seed", [3, 4])
def test_matches_independent_solver(mpc: ConvexMPC, seed: int) -> None:
    rng = np.random.default_rng(seed)
    x0, x_ref, feet, contact = scenario(rng, seed)
    sol = mpc.solve(x0, x_ref, feet, contact)
    p, q, a, lo, hi = mpc.build_qp(x0, x_ref, feet, contact)
    assert p.shape == (24 * H, 24 * H) and a.shape == (32 * H, 24 * H)
    z = independent_qp_solve(p, q, a, lo, hi)
    f_ind = z[12 * H :].reshape(H, 12)
    scale = max(np.abs(f_ind).max(), 1.0)
    np.testing.assert_allclose(sol.forces, f_ind, atol=1e-3 * scale)
    np.testing.assert_allclose(sol.states, z[: 12 * H].reshape(H, 12), atol=1e-4)


def test_constraint_pattern_is_fixed(mpc: ConvexMPC) -> None:
    rng = np.random.default_rng(5)
    a1 = mpc.build_qp(*scenario(rng, 0))[2]
    x0, x_ref, feet, _ = scenario(rng, 3)
    a2 = mpc.build_qp(x0, x_ref, feet, np.zeros((H, 4)), mu=0.9)[2]
    assert a1.nnz == a2.nnz
    np.testing.assert_array_equal(a1.indptr, a2.indptr)
    np.testing.assert_array_equal(a1.indices, a2.indices)
    assert not np.allclose(a1.data, a2.data)


def test_predicted_trajectory_matches_expm_simulation(mpc: ConvexMPC) -> None:
    rng = np.random.default_rng(11)
    x0, x_ref, feet, contact = scenario(rng, 4)
    sol = mpc.solve(x0, x_ref, feet, contact)
    x = x0.copy()
    for k in range(H):
        ad, bd, gd = expm_dynamics(MASS, INERTIA, 0.02, x_ref[k, 2], feet[k])
        x = ad @ x + bd @ sol.forces[k] + gd
        np.testing.assert_allclose(sol.states[k], x, atol=1e-5, rtol=1e-5)
    # and the symbolic step function is the same map
    xn = np.asarray(mpc.step_fn(x0, sol.forces[0], x_ref[0, 2], feet[0].ravel())).ravel()
    ad, bd, gd = expm_dynamics(MASS, INERTIA, 0.02, x_ref[0, 2], feet[0])
    np.testing.assert_allclose(xn, ad @ x0 + bd @ sol.forces[0] + gd, atol=1e-12)


def test_standing_balances_weight() -> None:
    mpc = ConvexMPC(MASS, INERTIA)
    sol = mpc.solve(*standing())
    assert not sol.fallback
    f = sol.forces.reshape(H, 4, 3)
    # the last step sags (no terminal cost: its force only affects x_H); the rest carry m·g
    np.testing.assert_allclose(f[:-1, :, 2].sum(axis=1), WEIGHT, rtol=1e-2)
    np.testing.assert_allclose(f[0, :, 2].sum(), WEIGHT, rtol=1e-3)  # the applied step
    assert np.abs(f[:, :, :2]).max() < 1e-2 * WEIGHT
    np.testing.assert_allclose(f[0, :, 2], WEIGHT / 4, rtol=2e-2)  # symmetric feet


def test_reference_opti_matches_osqp(mpc: ConvexMPC) -> None:
    rng = np.random.default_rng(21)
    x0, x_ref, feet, contact = scenario(rng, 1)
    sol = mpc.solve(x0, x_ref, feet, contact)
    ref = solve_reference_opti(mpc, x0, x_ref, feet, contact)
    assert ref.shape == (H, 12)
    np.testing.assert_allclose(sol.forces, ref, atol=1e-3 * np.abs(ref).max())


# --------------------------------------------------------------------------- warm start
def test_warm_start_in_place() -> None:
    rng = np.random.default_rng(2)
    mpc = ConvexMPC(MASS, INERTIA)
    first = scenario(rng, 0, yaw=0.3)
    cold0 = mpc.solve(*first)
    solver = mpc.solver
    x0, x_ref, feet, _ = first
    x1 = x0 + 1e-3 * rng.normal(size=12)
    x_ref1 = np.vstack([x_ref[1:], x_ref[-1:]])
    nxt = (x1, x_ref1, np.vstack([feet[1:], feet[-1:]]), trot_contact(1, H))
    warm = mpc.solve(*nxt)
    cold = ConvexMPC(MASS, INERTIA).solve(*nxt)
    assert mpc.solver is solver
    assert not warm.fallback and not cold0.fallback
    assert warm.iterations <= cold.iterations
    np.testing.assert_allclose(warm.forces, cold.forces, atol=1e-3 * WEIGHT)


def test_a_reset_mpc_solves_exactly_like_a_new_one() -> None:
    rng = np.random.default_rng(5)
    problems = [scenario(rng, t, yaw=0.1) for t in range(6)]
    used = ConvexMPC(MASS, INERTIA)
    for p in problems[:3]:
        used.solve(*p)
    used.reset()
    fresh = ConvexMPC(MASS, INERTIA)
    for p in problems[3:]:
        a, b = used.solve(*p), fresh.solve(*p)
        np.testing.assert_array_equal(a.forces, b.forces)
        assert a.iterations == b.iterations
    assert used.fallback_count == 0


# --------------------------------------------------------------------------- faults
def test_solver_failure_falls_back_to_static_split() -> None:
    cfg = MPCConfig(max_iter=1, eps_abs=1e-12, eps_rel=0.0, polish=False, accept_prim_res=1e-12)
    mpc = ConvexMPC(MASS, INERTIA, cfg)
    x0, x_ref, feet, contact = scenario(np.random.default_rng(0), 0)
    sol = mpc.solve(x0, x_ref, feet, contact)
    assert sol.fallback and sol.status != "solved" and sol.states is None
    assert mpc.fallback_count == 1
    f = sol.forces.reshape(H, 4, 3)
    np.testing.assert_allclose(f[:, :, 2].sum(axis=1), WEIGHT)
    assert np.all(f[contact == 0] == 0.0) and np.all(f[:, :, :2] == 0.0)


def test_failure_after_success_shifts_previous_plan(monkeypatch: pytest.MonkeyPatch) -> None:
    mpc = ConvexMPC(MASS, INERTIA)
    rng = np.random.default_rng(3)
    x0, x_ref, feet, contact = scenario(rng, 0)
    good = mpc.solve(x0, x_ref, feet, contact)
    assert not good.fallback
    # internal manipulation: cripple the persistent solver so that the next solve fails
    mpc.solver.update_settings(max_iter=1, eps_abs=1e-12, eps_rel=0.0, polishing=False)
    monkeypatch.setattr(mpc, "config", dataclasses.replace(mpc.config, accept_prim_res=1e-15))
    contact1 = trot_contact(1, H)
    bad = mpc.solve_safe(x0, x_ref, feet, contact1)
    assert bad.fallback and mpc.fallback_count == 1
    np.testing.assert_array_equal(bad.forces[:-1], good.forces[1:])
    last = bad.forces[-1].reshape(4, 3)
    np.testing.assert_allclose(last[:, 2], contact1[-1] * WEIGHT / contact1[-1].sum())
    # an incompatible plan (a leg in stance that the old plan had in swing): static split
    bad2 = mpc.solve_safe(x0, x_ref, feet, np.ones((H, 4)))
    assert bad2.fallback and mpc.fallback_count == 2
    np.testing.assert_allclose(bad2.forces.reshape(H, 4, 3)[:, :, 2], WEIGHT / 4)
    # once the solver works again, the same persistent instance recovers
    cfg = MPCConfig()
    mpc.solver.update_settings(max_iter=cfg.max_iter, eps_abs=cfg.eps_abs, eps_rel=cfg.eps_rel)
    mpc.solver.update_settings(polishing=True)
    monkeypatch.setattr(mpc, "config", cfg)
    again = mpc.solve(x0, x_ref, feet, contact)
    assert not again.fallback and mpc.fallback_count == 2
    np.testing.assert_allclose(again.forces, good.forces, atol=1e-3 * WEIGHT)


@pytest.mark.parametrize("where", ["x0", "x_ref", "feet", "shape", "contact"])
def test_solve_safe_never_raises(where: str) -> None:
    mpc = ConvexMPC(MASS, INERTIA)
    x0, x_ref, feet, contact = scenario(np.random.default_rng(1), 0)
    if where == "x0":
        x0[3] = np.nan
    elif where == "x_ref":
        x_ref[2, 5] = np.inf
    elif where == "feet":
        feet[0, 0, 0] = np.nan
    elif where == "shape":
        x0 = x0[:11]
    else:
        contact = np.full((H, 4), np.nan)
    sol = mpc.solve_safe(x0, x_ref, feet, contact)
    assert sol.fallback and mpc.fallback_count == 1
    assert sol.forces.shape == (H, 12) and np.isfinite(sol.forces).all()
    with pytest.raises(ValueError):
        mpc.solve(x0, x_ref, feet, contact)


def test_solve_safe_all_swing_gives_zero_forces() -> None:
    mpc = ConvexMPC(MASS, INERTIA)
    x0, x_ref, feet, _ = standing()
    x0[0] = np.nan
    sol = mpc.solve_safe(x0, x_ref, feet, np.zeros((H, 4)))
    assert sol.fallback and np.all(sol.forces == 0.0)
    ok = mpc.solve(*standing()[:3], np.zeros((H, 4)))  # a valid ballistic phase solves
    assert not ok.fallback and np.all(ok.forces == 0.0)


@pytest.mark.parametrize(
    "bad",
    [
        {"x0": np.zeros(13)},
        {"x_ref": np.zeros((H + 1, 12))},
        {"foot_rel_w": np.zeros((4, 2))},
        {"contact": np.full((H, 4), 0.5)},
        {"contact": np.ones((H, 3))},
        {"x0": np.r_[np.zeros(11), np.nan]},
        {"mu": -0.1},
        {"mu": float("nan")},
    ],
)
def test_solve_rejects_bad_inputs(mpc: ConvexMPC, bad: dict) -> None:
    x0, x_ref, feet, contact = standing()
    args = {"x0": x0, "x_ref": x_ref, "foot_rel_w": feet, "contact": contact, "mu": None}
    args.update(bad)
    count = mpc.fallback_count
    with pytest.raises(ValueError):
        mpc.solve(**args)
    assert mpc.fallback_count == count


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("horizon", 0),
        ("horizon", 51),
        ("horizon", 2.5),
        ("horizon", True),
        ("dt", 0.0),
        ("dt", 0.5),
        ("dt", float("nan")),
        ("mu", 0.0),
        ("mu", -1.0),
        ("fz_min", -1.0),
        ("fz_min", 200.0),
        ("fz_max", float("inf")),
        ("state_weights", (1.0,) * 11),
        ("state_weights", (1.0,) * 11 + (-1.0,)),
        ("state_weights", (1.0,) * 11 + (float("nan"),)),
        ("force_weight", 0.0),
        ("max_iter", 0),
        ("eps_abs", 0.0),
        ("polish", 1),
    ],
)
def test_config_validation(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field.split("[")[0]):
        MPCConfig(**{field: value})


@pytest.mark.parametrize(
    ("mass", "inertia"),
    [
        (0.0, INERTIA),
        (float("nan"), INERTIA),
        (MASS, np.eye(2)),
        (MASS, -INERTIA),
        (MASS, np.array([[1.0, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]])),
    ],
)
def test_constructor_validation(mass: float, inertia: np.ndarray) -> None:
    with pytest.raises(ValueError):
        ConvexMPC(mass, inertia)


def test_direct_solver_calls_match_the_public_osqp_api():
    """The hot path calls OSQP's compiled solver directly; the public wrapper gives the same
    plans, iterations and statuses on the same sequence of QPs."""
    fast, public = ConvexMPC(MASS, INERTIA), ConvexMPC(MASS, INERTIA)
    setup = public._setup

    def setup_public_only(*args):
        setup(*args)
        public._ext = None

    public._setup = setup_public_only
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    for t in range(30):
        a, b = fast.solve(*scenario(rng_a, t)), public.solve(*scenario(rng_b, t))
        assert fast._ext is not None and public._ext is None
        np.testing.assert_array_equal(a.forces, b.forces)
        assert (a.status, a.iterations, a.polished) == (b.status, b.iterations, b.polished)


def test_unpolished_plans_stay_close_to_the_polished_ones():
    """The locomotion controller runs OSQP without polishing: over a perturbed trot its first
    planned forces stay within 1 % of m·g of the polished ones (median) and 6 % at worst
    (measured: 0.37 N median, 5.6 N max over 200 such QPs; in the env loop 0.14 N, 2.1 N)."""
    from optistate_env.control.locomotion import ControllerConfig

    cfg = ControllerConfig().mpc
    assert cfg.polish is False
    polished = ConvexMPC(MASS, INERTIA, dataclasses.replace(cfg, polish=True))
    plain = ConvexMPC(MASS, INERTIA, cfg)
    rng = np.random.default_rng(1)
    diffs = []
    for t in range(60):
        args = scenario(rng, t, dt=cfg.dt)
        a, b = polished.solve(*args), plain.solve(*args)
        assert not a.fallback and not b.fallback and not b.polished
        diffs.append(np.abs(a.forces[0] - b.forces[0]).max())
    assert np.median(diffs) < 0.01 * WEIGHT and max(diffs) < 0.06 * WEIGHT
