"""Compiled right-hand side and stiff integrator of the kite-and-tether plant.

State layout
------------
The tether is a chain of ``n`` elements and ``n`` moving point masses (thesis §3.2.3).
Node indices run from the ground up: element ``e`` joins node ``e − 1`` (the fixed
ground attachment at the origin when ``e = 0``) to node ``e``; node ``n − 1`` is the kite,
node ``n − 2`` carries the control pod. ``X`` and ``V`` are (n, 3) arrays of positions
[m] and velocities [m/s]; ``rest`` the element rest lengths [m]; ``mass`` the node
masses [kg]. The single spring-damper tether (§3.2.2) is the same chain with ``n = 1``.
The constraint tether (§3.2.1) keeps the kite on a sphere of radius |r| and has its own
acceleration formula (``MODEL_CONSTRAINT``).

Integrator
----------
TR-BDF2 (Bank et al. 1985; Hosea & Shampine, Appl. Numer. Math. 20, 1996) written as a
three-stage ESDIRK with γ = 2 − √2: L-stable, stiffly accurate, second order, with an
embedded third-order companion for the error estimate, filtered through the iteration
matrix as in MATLAB's ode23tb so that it stays bounded on stiff modes. Implicit stages are
solved by simplified Newton on the velocities only: with x = x̃ + hd·v the stage equation
M(v − ṽ) − hd·F(x̃ + hd·v, v) = 0 has the iteration matrix S = M + hd·C + (hd)²·K, where
K and C are the tether's stiffness and damping matrices. S is block tridiagonal with 3×3
blocks (each node couples to its two neighbours), symmetric positive definite, and is
factorised once per step by block Gaussian elimination in O(n). Everything runs inside
numba; Python is entered once per control interval.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from kite_sim.aero import eval_piecewise_cubic
from kite_sim.wind import wind_velocity

# ---------------------------------------------------------------- parameter vector layout
P_GRAVITY = 0
P_RHO = 1
P_AREA = 2
P_CD0 = 3
P_K_INDUCED = 4
P_POWER = 5  # θ_p [rad], held over the interval
P_STEERING = 6  # u [rad], held over the interval
P_CS_MODE = 7  # 0: C_S = C_L, 1: C_S = 2πu
P_K0 = 8
P_C0 = 9
P_DIAMETER = 10
P_CDT = 11
P_REEL = 12  # reel speed [m/s], reel-out positive, held over the interval
P_T_START = 13  # time at which P_REST0 holds [s]
P_REST0 = 14  # rest length of the ground element at P_T_START [m]
P_MODEL = 15
P_AERO_ON = 16
P_DRAG_ON = 17
P_MIN_REST = 18  # floor of the ground element's rest length while reeling in [m]
P_GROUND_ON = 19  # 1: kite below z = 0 ends the run (0 only for hanging-tether tests)
N_PARAMS = 20

MODEL_CHAIN = 0
MODEL_CONSTRAINT = 1

#: smallest step [s]; below it the error test is waived (force discontinuities)
H_MIN = 1e-8

STATUS_OK = 0
STATUS_CRASHED = 1
STATUS_DIVERGED = 2
STATUS_STEP_FAILED = 3

# TR-BDF2 as ESDIRK: c = (0, γ, 1); A = [[0], [d, d], [w, w, d]]; b = A[2]
_GAMMA = 2.0 - math.sqrt(2.0)
_D = _GAMMA / 2.0
_W = math.sqrt(2.0) / 4.0
# b − b̂ with b̂ = ((1 − w)/3, (3w + 1)/3, d/3) the third-order companion
_E1 = (4.0 * _W - 1.0) / 3.0
_E2 = -1.0 / 3.0
_E3 = 2.0 * _D / 3.0


@numba.njit(cache=True)
def ground_rest_length(t: float, p: np.ndarray) -> float:
    """Rest length of the ground element at time t [m] (linear in t while reeling)."""
    r = p[P_REST0] + p[P_REEL] * (t - p[P_T_START])
    return r if r > p[P_MIN_REST] else p[P_MIN_REST]


@numba.njit(cache=True)
def ground_strain_rate_offset(t: float, length: float, l0: float, p: np.ndarray) -> float:
    """Part of the ground element's extension rate that is paid-out line, not strain [m/s].

    The damper acts on the strain rate: c0 dε/dt with ε = (l − l0)/l0 gives
    c (l̇ − (l/l0) l̇0). Without the second term, reeling out at 2 m/s would add a spurious
    c0/l0 · 2 m/s ≈ 5 kN to the tension. Zero while the rest length sits at its floor.
    """
    if p[P_REEL] == 0.0 or l0 <= p[P_MIN_REST]:
        return 0.0
    return length / l0 * p[P_REEL]


@numba.njit(cache=True)
def kite_aero_force(
    xk: np.ndarray,
    vk: np.ndarray,
    wk: np.ndarray,
    pod: np.ndarray,
    p: np.ndarray,
    brk: np.ndarray,
    cof: np.ndarray,
    out: np.ndarray,
) -> float:
    """Add the kite's aerodynamic force (thesis §3.1.2) to ``out``; return α [rad].

    v_a = ṙ − v_w; e_x ∥ v_a; e_y ∥ p × e_x; e_z = e_x × e_y; α = arccos(p·e_z) + θ_p;
    F = −½ρ|v_a|²S (C_D e_x + C_S(u) e_y + C_L(α) e_z), C_D = C_D0 + k C_L².
    ``pod`` is the unit pod vector p.
    """
    vax = vk[0] - wk[0]
    vay = vk[1] - wk[1]
    vaz = vk[2] - wk[2]
    speed = math.sqrt(vax * vax + vay * vay + vaz * vaz)
    if speed < 1e-9:
        return p[P_POWER]
    ex0, ex1, ex2 = vax / speed, vay / speed, vaz / speed
    # e_y ∥ p × e_x
    ey0 = pod[1] * ex2 - pod[2] * ex1
    ey1 = pod[2] * ex0 - pod[0] * ex2
    ey2 = pod[0] * ex1 - pod[1] * ex0
    ny = math.sqrt(ey0 * ey0 + ey1 * ey1 + ey2 * ey2)
    if ny < 1e-12:
        # pod vector along the airflow: the frame is undefined, drag only
        q = 0.5 * p[P_RHO] * speed * speed * p[P_AREA]
        out[0] -= q * p[P_CD0] * ex0
        out[1] -= q * p[P_CD0] * ex1
        out[2] -= q * p[P_CD0] * ex2
        return p[P_POWER]
    ey0 /= ny
    ey1 /= ny
    ey2 /= ny
    ez0 = ex1 * ey2 - ex2 * ey1
    ez1 = ex2 * ey0 - ex0 * ey2
    ez2 = ex0 * ey1 - ex1 * ey0
    cos_a = pod[0] * ez0 + pod[1] * ez1 + pod[2] * ez2
    if cos_a > 1.0:
        cos_a = 1.0
    elif cos_a < -1.0:
        cos_a = -1.0
    alpha = math.acos(cos_a) + p[P_POWER]
    cl = eval_piecewise_cubic(brk, cof, alpha)
    cd = p[P_CD0] + p[P_K_INDUCED] * cl * cl
    u = p[P_STEERING]
    if p[P_CS_MODE] == 0.0:
        cs = eval_piecewise_cubic(brk, cof, u)
    else:
        cs = 2.0 * math.pi * u
    q = 0.5 * p[P_RHO] * speed * speed * p[P_AREA]
    out[0] -= q * (cd * ex0 + cs * ey0 + cl * ez0)
    out[1] -= q * (cd * ex1 + cs * ey1 + cl * ez1)
    out[2] -= q * (cd * ex2 + cs * ey2 + cl * ez2)
    return alpha


@numba.njit(cache=True)
def pod_vector(X: np.ndarray, n: int, out: np.ndarray) -> None:
    """Unit vector from the kite to the node below it (the ground for n = 1)."""
    k = n - 1
    if n >= 2:
        d0 = X[k - 1, 0] - X[k, 0]
        d1 = X[k - 1, 1] - X[k, 1]
        d2 = X[k - 1, 2] - X[k, 2]
    else:
        d0, d1, d2 = -X[k, 0], -X[k, 1], -X[k, 2]
    nd = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if nd < 1e-12:
        out[0], out[1], out[2] = 0.0, 0.0, -1.0
    else:
        out[0], out[1], out[2] = d0 / nd, d1 / nd, d2 / nd


@numba.njit(cache=True)
def add_kite_aero(X, V, W, n, p, brk, cof, F, aux) -> None:
    """Add the kite's aerodynamic force to F[n − 1]; aux[3] = α, aux[4:7] = pod vector."""
    pod = np.empty(3)
    pod_vector(X, n, pod)
    aux[4], aux[5], aux[6] = pod[0], pod[1], pod[2]
    aux[3] = p[P_POWER]
    if p[P_AERO_ON] != 0.0:
        aux[3] = kite_aero_force(X[n - 1], V[n - 1], W[n - 1], pod, p, brk, cof, F[n - 1])


@numba.njit(cache=True)
def chain_forces(
    t: float,
    X: np.ndarray,
    V: np.ndarray,
    n: int,
    rest: np.ndarray,
    mass: np.ndarray,
    p: np.ndarray,
    brk: np.ndarray,
    cof: np.ndarray,
    wp: np.ndarray,
    gust: np.ndarray,
    F: np.ndarray,
    W: np.ndarray,
    aux: np.ndarray,
) -> None:
    """Total force on every node of the chain [N] into ``F`` (n, 3).

    Spring-damper per taut element (l ≥ l0): tension T = k(l − l0) + c (v_b − v_a)·d with
    k = k0/l0, c = c0/l0 (for the ground element while reeling, the damper acts on the
    strain rate, see :func:`ground_strain_rate_offset`); slack elements carry no spring, damping or drag force (§3.2.3).
    Cable drag ½ρ|v_a,⊥|² (diameter × l) C_D^t against v_a,⊥ of the element's mean
    aerodynamic velocity, split equally over its two nodes; gravity on every node; the
    kite's aerodynamic force on the top node. ``W`` receives the wind at each node.
    ``aux`` receives: [0:3] force on the ground attachment, [3] α, [4:7] pod vector.
    """
    g = p[P_GRAVITY]
    wind0 = np.empty(3)
    wind_velocity(0.0, t, wp, gust, wind0)
    for i in range(n):
        F[i, 0] = 0.0
        F[i, 1] = 0.0
        F[i, 2] = -mass[i] * g
        wind_velocity(X[i, 2], t, wp, gust, W[i])
    aux[0] = 0.0
    aux[1] = 0.0
    aux[2] = 0.0
    k0 = p[P_K0]
    c0 = p[P_C0]
    drag_on = p[P_DRAG_ON] != 0.0
    half_drag = 0.5 * p[P_RHO] * p[P_DIAMETER] * p[P_CDT]
    for e in range(n):
        l0 = ground_rest_length(t, p) if e == 0 else rest[e]
        if e == 0:
            ax, ay, az = 0.0, 0.0, 0.0
            avx, avy, avz = 0.0, 0.0, 0.0
            awx, awy, awz = wind0[0], wind0[1], wind0[2]
        else:
            ax, ay, az = X[e - 1, 0], X[e - 1, 1], X[e - 1, 2]
            avx, avy, avz = V[e - 1, 0], V[e - 1, 1], V[e - 1, 2]
            awx, awy, awz = W[e - 1, 0], W[e - 1, 1], W[e - 1, 2]
        dx = X[e, 0] - ax
        dy = X[e, 1] - ay
        dz = X[e, 2] - az
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length < l0 or length <= 0.0:
            continue  # slack
        ux, uy, uz = dx / length, dy / length, dz / length
        rvx = V[e, 0] - avx
        rvy = V[e, 1] - avy
        rvz = V[e, 2] - avz
        extension_rate = rvx * ux + rvy * uy + rvz * uz
        if e == 0:
            extension_rate -= ground_strain_rate_offset(t, length, l0, p)
        tension = (k0 * (length - l0) + c0 * extension_rate) / l0
        fx, fy, fz = tension * ux, tension * uy, tension * uz
        F[e, 0] -= fx
        F[e, 1] -= fy
        F[e, 2] -= fz
        if e > 0:
            F[e - 1, 0] += fx
            F[e - 1, 1] += fy
            F[e - 1, 2] += fz
        else:
            aux[0] += fx
            aux[1] += fy
            aux[2] += fz
        if drag_on:
            # mean aerodynamic velocity ṙ − v_w of the two nodes
            vax = 0.5 * (V[e, 0] - W[e, 0] + avx - awx)
            vay = 0.5 * (V[e, 1] - W[e, 1] + avy - awy)
            vaz = 0.5 * (V[e, 2] - W[e, 2] + avz - awz)
            vpar = vax * ux + vay * uy + vaz * uz
            px = vax - vpar * ux
            py = vay - vpar * uy
            pz = vaz - vpar * uz
            vperp = math.sqrt(px * px + py * py + pz * pz)
            s = -0.5 * half_drag * length * vperp  # half of the drag to each node
            F[e, 0] += s * px
            F[e, 1] += s * py
            F[e, 2] += s * pz
            if e > 0:
                F[e - 1, 0] += s * px
                F[e - 1, 1] += s * py
                F[e - 1, 2] += s * pz
            else:
                aux[0] += s * px
                aux[1] += s * py
                aux[2] += s * pz
    add_kite_aero(X, V, W, n, p, brk, cof, F, aux)


@numba.njit(cache=True)
def accelerations(
    t: float,
    X: np.ndarray,
    V: np.ndarray,
    n: int,
    rest: np.ndarray,
    mass: np.ndarray,
    p: np.ndarray,
    brk: np.ndarray,
    cof: np.ndarray,
    wp: np.ndarray,
    gust: np.ndarray,
    F: np.ndarray,
    W: np.ndarray,
    aux: np.ndarray,
    A: np.ndarray,
) -> None:
    """Node accelerations [m/s²] into ``A``; forces are left in ``F``.

    For the constraint tether the kite (n = 1) is kept on the sphere |r| = ℓ(t) by the
    ideal tether tension: r̈ = P⊥ f/m + r̂ (ℓ̇² − |ṙ|²)/|r|, with P⊥ the projector onto the
    tangent plane; the tension is reported as the ground force.
    """
    if p[P_MODEL] == MODEL_CONSTRAINT:
        g = p[P_GRAVITY]
        wind_velocity(X[0, 2], t, wp, gust, W[0])
        F[0, 0] = 0.0
        F[0, 1] = 0.0
        F[0, 2] = -mass[0] * g
        add_kite_aero(X, V, W, 1, p, brk, cof, F, aux)
        r = math.sqrt(X[0, 0] ** 2 + X[0, 1] ** 2 + X[0, 2] ** 2)
        rh0, rh1, rh2 = X[0, 0] / r, X[0, 1] / r, X[0, 2] / r
        m = mass[0]
        fr = (F[0, 0] * rh0 + F[0, 1] * rh1 + F[0, 2] * rh2) / m
        v2 = V[0, 0] ** 2 + V[0, 1] ** 2 + V[0, 2] ** 2
        radial = (p[P_REEL] ** 2 - v2) / r
        for j in range(3):
            rh = X[0, j] / r
            A[0, j] = F[0, j] / m - fr * rh + radial * rh
        tension = m * (fr - radial)
        aux[0] = tension * rh0
        aux[1] = tension * rh1
        aux[2] = tension * rh2
        return
    chain_forces(t, X, V, n, rest, mass, p, brk, cof, wp, gust, F, W, aux)
    for i in range(n):
        inv = 1.0 / mass[i]
        A[i, 0] = F[i, 0] * inv
        A[i, 1] = F[i, 1] * inv
        A[i, 2] = F[i, 2] * inv


# ------------------------------------------------------------------ linear algebra (3×3)
@numba.njit(cache=True, inline="always")
def _inv3(a: np.ndarray, out: np.ndarray) -> None:
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[1, 0] = c01 * inv
    out[2, 0] = c02 * inv
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * inv
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * inv
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv


@numba.njit(cache=True)
def element_jacobians(
    t: float, X: np.ndarray, V: np.ndarray, n: int, rest: np.ndarray, p: np.ndarray, Ke: np.ndarray, Ce: np.ndarray
) -> None:
    """Stiffness and damping blocks of each element [N/m], [N s/m] into Ke, Ce (n, 3, 3).

    For a taut element with unit vector d, K = k dd^T + (T_s/l)(I − dd^T) (the geometric
    stiffness of the spring tension T_s = k(l − l0)) and C = c dd^T; slack elements and
    the constraint model give zero. The force on the element's upper node changes by
    −K δ(x_b − x_a) − C δ(v_b − v_a).
    """
    for e in range(n):
        for i in range(3):
            for j in range(3):
                Ke[e, i, j] = 0.0
                Ce[e, i, j] = 0.0
    if p[P_MODEL] == MODEL_CONSTRAINT:
        return
    k0 = p[P_K0]
    c0 = p[P_C0]
    for e in range(n):
        l0 = ground_rest_length(t, p) if e == 0 else rest[e]
        if e == 0:
            dx, dy, dz = X[0, 0], X[0, 1], X[0, 2]
        else:
            dx = X[e, 0] - X[e - 1, 0]
            dy = X[e, 1] - X[e - 1, 1]
            dz = X[e, 2] - X[e - 1, 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length < l0 or length <= 0.0:
            continue
        d = (dx / length, dy / length, dz / length)
        k = k0 / l0
        c = c0 / l0
        geo = k * (length - l0) / length
        for i in range(3):
            for j in range(3):
                dd = d[i] * d[j]
                Ke[e, i, j] = k * dd + geo * ((1.0 if i == j else 0.0) - dd)
                Ce[e, i, j] = c * dd


@numba.njit(cache=True)
def factor_iteration_matrix(
    n: int, mass: np.ndarray, Ke: np.ndarray, Ce: np.ndarray, hd: float, Dinv: np.ndarray, Lb: np.ndarray, Ob: np.ndarray
) -> None:
    """Block-LU of S = M + hd·C + (hd)²·K (block tridiagonal, 3×3 blocks).

    Off-diagonal block between nodes i and i+1 is O_i = −(hd C + hd² K) of element i+1;
    the diagonal block of node i sums the blocks of its elements i and i+1.
    Stores D'_i^{-1} in Dinv and L_i = O_{i−1}^T D'_{i−1}^{-1} in Lb.
    """
    h2 = hd * hd
    D = np.empty((3, 3))
    tmp = np.empty((3, 3))
    for i in range(n):
        for a in range(3):
            for b in range(3):
                s = hd * Ce[i, a, b] + h2 * Ke[i, a, b]
                if i + 1 < n:
                    s2 = hd * Ce[i + 1, a, b] + h2 * Ke[i + 1, a, b]
                    s += s2
                    Ob[i, a, b] = -s2
                D[a, b] = s
            D[a, a] += mass[i]
        if i > 0:
            # D'_i = D_i − L_i O_{i−1}, L_i = O_{i−1}^T D'_{i−1}^{-1}  (O symmetric)
            for a in range(3):
                for b in range(3):
                    s = 0.0
                    for c in range(3):
                        s += Ob[i - 1, c, a] * Dinv[i - 1, c, b]
                    Lb[i, a, b] = s
            for a in range(3):
                for b in range(3):
                    s = 0.0
                    for c in range(3):
                        s += Lb[i, a, c] * Ob[i - 1, c, b]
                    tmp[a, b] = D[a, b] - s
            _inv3(tmp, Dinv[i])
        else:
            _inv3(D, Dinv[i])


@numba.njit(cache=True)
def solve_iteration_matrix(n: int, Dinv: np.ndarray, Lb: np.ndarray, Ob: np.ndarray, r: np.ndarray, x: np.ndarray) -> None:
    """Solve S x = r with the factors of :func:`factor_iteration_matrix` (r is overwritten)."""
    for i in range(1, n):
        for a in range(3):
            s = 0.0
            for c in range(3):
                s += Lb[i, a, c] * r[i - 1, c]
            r[i, a] -= s
    for i in range(n - 1, -1, -1):
        for a in range(3):
            s = r[i, a]
            if i + 1 < n:
                for c in range(3):
                    s -= Ob[i, a, c] * x[i + 1, c]
            r[i, a] = s
        for a in range(3):
            x[i, a] = Dinv[i, a, 0] * r[i, 0] + Dinv[i, a, 1] * r[i, 1] + Dinv[i, a, 2] * r[i, 2]


# --------------------------------------------------------------------------- integrator
@numba.njit(cache=True)
def _wrms(Ax: np.ndarray, Av: np.ndarray, X0: np.ndarray, X1: np.ndarray, V0: np.ndarray, V1: np.ndarray,
          n: int, rtol: float, atol_x: float, atol_v: float) -> float:
    s = 0.0
    for i in range(n):
        for j in range(3):
            sx = atol_x + rtol * max(abs(X0[i, j]), abs(X1[i, j]))
            sv = atol_v + rtol * max(abs(V0[i, j]), abs(V1[i, j]))
            s += (Ax[i, j] / sx) ** 2 + (Av[i, j] / sv) ** 2
    return math.sqrt(s / (6.0 * n))


@numba.njit(cache=True)
def _stage(
    ts: float, hd: float, Xt: np.ndarray, Vt: np.ndarray, Vs: np.ndarray, Xs: np.ndarray, As: np.ndarray,
    n: int, rest: np.ndarray, mass: np.ndarray, p: np.ndarray, brk: np.ndarray, cof: np.ndarray,
    wp: np.ndarray, gust: np.ndarray, F: np.ndarray, W: np.ndarray, aux: np.ndarray,
    Dinv: np.ndarray, Lb: np.ndarray, Ob: np.ndarray, R: np.ndarray, dV: np.ndarray,
    rtol: float, atol_v: float, max_iter: int,
) -> int:
    """Simplified Newton for one implicit stage: find V with M(V − Ṽ) = hd F(X̃ + hd V, V).

    ``Vs`` holds the initial guess on entry and the solution on exit; ``Xs`` the stage
    positions; ``As`` the stage accelerations (V − Ṽ)/hd. Returns iterations used, or −1
    if the iteration did not converge.
    """
    prev = 1e300
    for it in range(max_iter):
        for i in range(n):
            for j in range(3):
                Xs[i, j] = Xt[i, j] + hd * Vs[i, j]
        chain_or_constraint = p[P_MODEL]
        if chain_or_constraint == MODEL_CONSTRAINT:
            accelerations(ts, Xs, Vs, n, rest, mass, p, brk, cof, wp, gust, F, W, aux, As)
            for i in range(n):
                for j in range(3):
                    F[i, j] = As[i, j] * mass[i]
        else:
            chain_forces(ts, Xs, Vs, n, rest, mass, p, brk, cof, wp, gust, F, W, aux)
        for i in range(n):
            for j in range(3):
                R[i, j] = hd * F[i, j] - mass[i] * (Vs[i, j] - Vt[i, j])
        solve_iteration_matrix(n, Dinv, Lb, Ob, R, dV)
        s = 0.0
        for i in range(n):
            for j in range(3):
                Vs[i, j] += dV[i, j]
                sc = atol_v + rtol * abs(Vs[i, j])
                s += (dV[i, j] / sc) ** 2
        norm = math.sqrt(s / (3.0 * n))
        if not math.isfinite(norm):
            return -1
        if norm < 1e-3 or (it > 0 and norm < 0.03 and norm < 0.5 * prev):
            for i in range(n):
                for j in range(3):
                    Xs[i, j] = Xt[i, j] + hd * Vs[i, j]
                    As[i, j] = (Vs[i, j] - Vt[i, j]) / hd
            return it + 1
        if it > 1 and norm > 0.9 * prev:
            return -1
        prev = norm
    return -1


# nogil: a Dask worker (or any host with a busy event-loop thread) otherwise forces the
# integrating thread to hand the GIL over every switch interval
@numba.njit(cache=True, nogil=True)
def advance(
    t0: float,
    t1: float,
    h: float,
    X: np.ndarray,
    V: np.ndarray,
    A: np.ndarray,
    n: int,
    rest: np.ndarray,
    mass: np.ndarray,
    p: np.ndarray,
    brk: np.ndarray,
    cof: np.ndarray,
    wp: np.ndarray,
    gust: np.ndarray,
    tol: np.ndarray,
    aux: np.ndarray,
    stats: np.ndarray,
) -> tuple:
    """Integrate the plant from t0 to t1 in place.

    ``tol`` = (rtol, atol_x, atol_v, max_step). ``A`` returns the accelerations at t1
    (also used as the first stage: the method is stiffly accurate, first-same-as-last).
    ``stats`` accumulates [accepted steps, rejected steps, force evaluations, Newton
    failures]. Returns (time reached, next step size, status).
    """
    rtol, atol_x, atol_v, hmax = tol[0], tol[1], tol[2], tol[3]
    F = np.empty((n, 3))
    W = np.empty((n, 3))
    X0 = X.copy()
    V0 = V.copy()
    A0 = np.empty((n, 3))
    Xt = np.empty((n, 3))
    Vt = np.empty((n, 3))
    X2 = np.empty((n, 3))
    V2 = np.empty((n, 3))
    A2 = np.empty((n, 3))
    X3 = np.empty((n, 3))
    V3 = np.empty((n, 3))
    A3 = np.empty((n, 3))
    R = np.empty((n, 3))
    dV = np.empty((n, 3))
    Ex = np.empty((n, 3))
    Ev = np.empty((n, 3))
    Ke = np.empty((n, 3, 3))
    Ce = np.empty((n, 3, 3))
    Dinv = np.empty((n, 3, 3))
    Lb = np.empty((n, 3, 3))
    Ob = np.empty((n, 3, 3))
    accelerations(t0, X, V, n, rest, mass, p, brk, cof, wp, gust, F, W, aux, A0)
    stats[2] += 1
    t = t0
    if h > hmax:
        h = hmax
    while t < t1:
        last = False
        if t + h >= t1 - 1e-12 * max(1.0, abs(t1)):
            h_try = t1 - t
            last = True
        else:
            h_try = h
            # avoid a tiny final step: stretch or split evenly
            if t + 1.5 * h_try > t1:
                h_try = 0.5 * (t1 - t)
        if h_try < H_MIN:
            if last:
                h_try = max(h_try, 1e-15)
            else:
                h_try = H_MIN
        hd = _D * h_try
        element_jacobians(t, X0, V0, n, rest, p, Ke, Ce)
        factor_iteration_matrix(n, mass, Ke, Ce, hd, Dinv, Lb, Ob)
        # stage 2 at t + γh (trapezoidal rule): Z = y0 + h d (K1 + K2)
        for i in range(n):
            for j in range(3):
                Xt[i, j] = X0[i, j] + hd * V0[i, j]
                Vt[i, j] = V0[i, j] + hd * A0[i, j]
                V2[i, j] = Vt[i, j] + hd * A0[i, j]
        it2 = _stage(t + _GAMMA * h_try, hd, Xt, Vt, V2, X2, A2, n, rest, mass, p, brk, cof, wp, gust,
                     F, W, aux, Dinv, Lb, Ob, R, dV, rtol, atol_v, 8)
        it3 = -1
        if it2 > 0:
            stats[2] += it2
            # stage 3 at t + h (BDF2): Z = y0 + h (w K1 + w K2 + d K3)
            for i in range(n):
                for j in range(3):
                    Xt[i, j] = X0[i, j] + h_try * _W * (V0[i, j] + V2[i, j])
                    Vt[i, j] = V0[i, j] + h_try * _W * (A0[i, j] + A2[i, j])
                    V3[i, j] = Vt[i, j] + hd * A2[i, j]
            it3 = _stage(t + h_try, hd, Xt, Vt, V3, X3, A3, n, rest, mass, p, brk, cof, wp, gust,
                         F, W, aux, Dinv, Lb, Ob, R, dV, rtol, atol_v, 8)
        if it3 < 0:
            stats[3] += 1
            stats[1] += 1
            if h_try <= H_MIN:
                return t, h, STATUS_STEP_FAILED
            h = 0.25 * h_try
            continue
        stats[2] += it3
        # error estimate h Σ (b − b̂) K, filtered by the iteration matrix (Hosea–Shampine):
        # velocity part a_v = S^{-1}(M e_v − hd K e_x), position part a_x = e_x + hd a_v
        for i in range(n):
            for j in range(3):
                Ex[i, j] = h_try * (_E1 * V0[i, j] + _E2 * V2[i, j] + _E3 * V3[i, j])
                Ev[i, j] = h_try * (_E1 * A0[i, j] + _E2 * A2[i, j] + _E3 * A3[i, j])
        for i in range(n):
            for j in range(3):
                R[i, j] = mass[i] * Ev[i, j]
        for e in range(n):
            # element e couples node e−1 and node e: K (x_e − x_{e−1})
            for a in range(3):
                s = 0.0
                for b in range(3):
                    dxb = Ex[e, b] - (Ex[e - 1, b] if e > 0 else 0.0)
                    s += Ke[e, a, b] * dxb
                R[e, a] -= hd * s
                if e > 0:
                    R[e - 1, a] += hd * s
        solve_iteration_matrix(n, Dinv, Lb, Ob, R, dV)
        for i in range(n):
            for j in range(3):
                Ex[i, j] += hd * dV[i, j]
        err = _wrms(Ex, dV, X0, X3, V0, V3, n, rtol, atol_x, atol_v)
        if not math.isfinite(err):
            stats[1] += 1
            if h_try <= H_MIN:
                return t, h, STATUS_DIVERGED
            h = 0.25 * h_try
            continue
        # at the smallest step an element switching between slack and taut (a jump in the
        # force) cannot be resolved any further: accept it rather than stall
        if err > 1.0 and h_try > H_MIN:
            stats[1] += 1
            h = h_try * max(0.2, 0.9 * err ** (-1.0 / 3.0))
            continue
        # accept
        stats[0] += 1
        t = t1 if last else t + h_try
        for i in range(n):
            for j in range(3):
                X0[i, j] = X3[i, j]
                V0[i, j] = V3[i, j]
                A0[i, j] = A3[i, j]
        if p[P_MODEL] == MODEL_CONSTRAINT:
            # remove the drift off the sphere |r| = ℓ(t) that the index reduction allows
            ell = p[P_REST0] + p[P_REEL] * (t - p[P_T_START])
            r = math.sqrt(X0[0, 0] ** 2 + X0[0, 1] ** 2 + X0[0, 2] ** 2)
            vr = (X0[0, 0] * V0[0, 0] + X0[0, 1] * V0[0, 1] + X0[0, 2] * V0[0, 2]) / r
            for j in range(3):
                rh = X0[0, j] / r
                X0[0, j] = ell * rh
                V0[0, j] += (p[P_REEL] - vr) * rh
            accelerations(t, X0, V0, n, rest, mass, p, brk, cof, wp, gust, F, W, aux, A0)
            stats[2] += 1
        fac = 0.9 * err ** (-1.0 / 3.0) if err > 1e-10 else 5.0
        fac = min(5.0, max(0.2, fac))
        if not last or fac < 1.0:
            h = min(hmax, h_try * fac)
        # events
        kite = n - 1
        bad = False
        for i in range(n):
            for j in range(3):
                if not (math.isfinite(X0[i, j]) and math.isfinite(V0[i, j])) or abs(V0[i, j]) > 1e4:
                    bad = True
        if bad:
            for i in range(n):
                for j in range(3):
                    X[i, j] = X0[i, j]
                    V[i, j] = V0[i, j]
                    A[i, j] = A0[i, j]
            return t, h, STATUS_DIVERGED
        if X0[kite, 2] < 0.0 and p[P_GROUND_ON] != 0.0:
            for i in range(n):
                for j in range(3):
                    X[i, j] = X0[i, j]
                    V[i, j] = V0[i, j]
                    A[i, j] = A0[i, j]
            return t, h, STATUS_CRASHED
    for i in range(n):
        for j in range(3):
            X[i, j] = X0[i, j]
            V[i, j] = V0[i, j]
    # exact accelerations and aux (ground force, α, pod) at the final state
    accelerations(t, X, V, n, rest, mass, p, brk, cof, wp, gust, F, W, aux, A)
    stats[2] += 1
    return t, h, STATUS_OK
