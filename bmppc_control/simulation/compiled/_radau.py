"""Radau IIA of order 5 written for numba: the compiled loop's own stiff integrator.

Why it exists: on a compiled loop, scipy's ``Radau`` spends most of a run in
its own Python code per step, not in the right-hand side. The same method
compiled beside the loop removes that cost. It is the three-stage Radau IIA
collocation method of Hairer and Wanner (*Solving ODEs II*, IV.8, the
RADAU5 code), with the Newton iteration, error estimate and step-size
strategy that ``scipy.integrate.Radau`` also uses, so both paths take
steps of the same kind at the same tolerances.

Nothing here is an equation of the paper. The integrator is the same for
every loop: it takes the loop's compiled function ``core(t, z, P) ->
(dz, y, margin)`` as its first argument, a numba first-class function of
one signature (:func:`core_signature`), so :func:`radau_advance` is compiled
once per machine and kept in numba's disk cache (:mod:`._integrator`), and a
new loop compiles only its own ``core``. Exceptions raised in ``core`` (a user
function's bad value) reach the caller through it.

State between calls lives in arrays the caller owns (:func:`radau_state`
makes them), so a fault raised by a user function inside a step leaves
the last accepted step readable:

- ``S`` (floats): t, t_old, h_abs, h_abs_old, error_norm_old, margin at t,
  exit time, exit margin, last step h;
- ``K`` (ints): accepted steps, rhs calls, Jacobians, LU decompositions,
  whether the Jacobian is current, whether a previous step exists, output
  times recorded;
- ``y, y_old, f, J, Q``: the state, the state at t_old, dz/dt at t, the
  Jacobian and the dense output's coefficients, 3 x n:
  y(t_old + s h) = y_old + s Q[0] + s^2 Q[1] + s^3 Q[2].
"""

import numpy as np

# --- constants and the helpers that do not call the loop -----------------------------
# (scalar loops rather than array expressions: numba compiles each array expression
# into a kernel of its own, which cost seconds here)
_S6 = 6.0 ** 0.5
# Radau IIA nodes, error-estimate weights, and the eigen-decomposition of A^-1
# (T^-1 A^-1 T = blockdiag(MU_REAL, [[a, b], [-b, a]]), MU_COMPLEX = a - i b)
RADAU_C = np.array([(4.0 - _S6) / 10.0, (4.0 + _S6) / 10.0, 1.0])
RADAU_E = np.array([-13.0 - 7.0 * _S6, -13.0 + 7.0 * _S6, -1.0]) / 3.0
RADAU_MU_REAL = 3.0 + 3.0 ** (2.0 / 3.0) - 3.0 ** (1.0 / 3.0)
RADAU_MU_COMPLEX = (3.0 + 0.5 * (3.0 ** (1.0 / 3.0) - 3.0 ** (2.0 / 3.0))
                    - 0.5j * (3.0 ** (5.0 / 6.0) + 3.0 ** (7.0 / 6.0)))
RADAU_T = np.array([
    [0.09443876248897524, -0.14125529502095421, 0.03002919410514742],
    [0.25021312296533332, 0.20412935229379994, -0.38294211275726192],
    [1.0, 1.0, 0.0]])
RADAU_TI = np.array([
    [4.17871859155190428, 0.32768282076106237, 0.52337644549944951],
    [-4.17871859155190428, -0.32768282076106237, 0.47662355450055044],
    [0.50287263494578682, -2.57192694985560522, 0.59603920482822492]])
# dense output: y(t_old + s h) = y_old + sum_k (sum_i P[i, k] Z[i]) s^(k+1)
RADAU_P = np.array([
    [13.0 / 3.0 + 7.0 * _S6 / 3.0, -23.0 / 3.0 - 22.0 * _S6 / 3.0, 10.0 / 3.0 + 5.0 * _S6],
    [13.0 / 3.0 - 7.0 * _S6 / 3.0, -23.0 / 3.0 + 22.0 * _S6 / 3.0, 10.0 / 3.0 - 5.0 * _S6],
    [1.0 / 3.0, -8.0 / 3.0, 10.0 / 3.0]])
RADAU_PT = np.ascontiguousarray(RADAU_P.T)
RADAU_NEWTON_MAXITER = 6
RADAU_MIN_FACTOR = 0.2
RADAU_MAX_FACTOR = 10.0
RADAU_EPS = 2.220446049250313e-16
RADAU_JAC_DIFF_BIG = RADAU_EPS ** 0.25     # as scipy's num_jac: a column change this large
RADAU_JAC_MIN_FACTOR = 1e3 * RADAU_EPS     # shrinks the increment, down to this factor
RADAU_CROSSING_ULPS = 4.0   # an exit is located to this many ulps of t (see driver.locate)

# return codes of radau_advance
RADAU_TARGET, RADAU_EXIT, RADAU_FAILED, RADAU_PAUSE = 0, 1, 2, 3


def _radau_rms(v, scale):
    s = 0.0
    for k in range(v.size):
        s += (v[k] / scale[k]) ** 2
    return (s / max(v.size, 1)) ** 0.5


def _radau_axpy(a, x, y):
    """a x + y, as a new array."""
    out = np.empty(y.size)
    for k in range(y.size):
        out[k] = a * x[k] + y[k]
    return out


def _radau_predict(h_abs, h_abs_old, error_norm, error_norm_old):
    if error_norm == 0.0:
        return RADAU_MAX_FACTOR
    multiplier = 1.0
    if error_norm_old >= 0.0 and h_abs_old > 0.0:
        multiplier = h_abs / h_abs_old * (error_norm_old / error_norm) ** 0.25
    return min(1.0, multiplier) * error_norm ** -0.25


def _radau_dense(Q, y_old, s):
    out = np.empty(y_old.size)
    for k in range(y_old.size):
        out[k] = y_old[k] + s * (Q[0, k] + s * (Q[1, k] + s * Q[2, k]))
    return out


def _radau_mix(M, X):
    """M @ X for a 3 x 3 constant M and 3 x n stage values X."""
    n = X.shape[1]
    out = np.zeros((3, n))
    for i in range(3):
        for k in range(3):
            for j in range(n):
                out[i, j] += M[i, k] * X[k, j]
    return out


def _radau_lu(mu, J):
    """LU with partial pivoting of mu I - J (complex): (LU, pivots)."""
    n = J.shape[0]
    LU = np.empty((n, n), dtype=np.complex128)
    for i in range(n):
        for j in range(n):
            LU[i, j] = -J[i, j]
        LU[i, i] += mu
    piv = np.arange(n)
    for k in range(n):
        p = k
        best = abs(LU[k, k])
        for i in range(k + 1, n):
            if abs(LU[i, k]) > best:
                best, p = abs(LU[i, k]), i
        if p != k:
            for j in range(n):
                tmp = LU[k, j]
                LU[k, j] = LU[p, j]
                LU[p, j] = tmp
            tmp_p = piv[k]
            piv[k] = piv[p]
            piv[p] = tmp_p
        if LU[k, k] != 0:
            for i in range(k + 1, n):
                LU[i, k] /= LU[k, k]
                for j in range(k + 1, n):
                    LU[i, j] -= LU[i, k] * LU[k, j]
    return LU, piv


def _radau_solve(LU, piv, b):
    """x with (LU) x = b (b complex, length n)."""
    n = b.size
    x = np.empty(n, dtype=np.complex128)
    for i in range(n):
        x[i] = b[piv[i]]
    for i in range(n):
        for j in range(i):
            x[i] -= LU[i, j] * x[j]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            x[i] -= LU[i, j] * x[j]
        x[i] /= LU[i, i]
    return x


def _radau_error(LUr, pr, f, Z, h):
    """The error estimate (mu_real/h I - J)^-1 (f + (E . Z) / h), real."""
    n = f.size
    b = np.empty(n, dtype=np.complex128)
    for k in range(n):
        b[k] = f[k] + (RADAU_E[0] * Z[0, k] + RADAU_E[1] * Z[1, k] + RADAU_E[2] * Z[2, k]) / h
    return _radau_solve(LUr, pr, b).real.copy()


# --- the loop's steps: each takes the loop's compiled core as its first argument -------
def _radau_f(core, t, z, P, top, K):
    K[1] += 1
    return core(min(t, top), z, P)


def _radau_jac(core, t, y, f, P, top, K, J):
    """J[:, k] = (f(y + d e_k) - f(y)) / d, in place.

    d starts at sqrt(eps) max(|y_k|, 1); a column whose largest change exceeds
    eps^(1/4) of the larger |f| there (the change is not linear in d: next to a funnel
    boundary, where dT/dxi ~ 1/margin, the step crosses into the mapping's guard) is
    differenced again with d / 10, down to 1e3 eps max(|y_k|, 1), as scipy's num_jac
    shrinks such a column's factor.
    """
    n = y.size
    z = y.copy()
    for k in range(n):
        factor = 1.4901161193847656e-08
        while True:
            z[k] = y[k] + factor * max(abs(y[k]), 1.0)
            d = z[k] - y[k]
            fk = _radau_f(core, t, z, P, top, K)[0]
            big = 0.0
            for i in range(n):
                J[i, k] = (fk[i] - f[i]) / d
                scale = max(abs(f[i]), abs(fk[i]))
                if abs(fk[i] - f[i]) > RADAU_JAC_DIFF_BIG * scale:
                    big = 1.0
            if big == 0.0 or factor * 0.1 < RADAU_JAC_MIN_FACTOR:
                break
            factor *= 0.1
        z[k] = y[k]
    K[2] += 1
    K[4] = 1


def _radau_newton(core, t, y, h, Z0, scale, tol, LUr, pr, LUc, pc, P, top, K):
    """The collocation system by simplified Newton iterations in the transformed
    variables W = T^-1 Z: (converged, iterations, Z, rate)."""
    n = y.size
    Mr = RADAU_MU_REAL / h
    Mc = RADAU_MU_COMPLEX / h
    W = _radau_mix(RADAU_TI, Z0)
    Z = Z0.copy()
    F = np.empty((3, n))
    br = np.empty(n, dtype=np.complex128)
    bc = np.empty(n, dtype=np.complex128)
    dW_norm_old = -1.0
    rate = -1.0
    for k in range(RADAU_NEWTON_MAXITER):
        for i in range(3):
            Fi = _radau_f(core, t + h * RADAU_C[i], _radau_axpy(1.0, Z[i], y), P, top, K)[0]
            for j in range(n):
                if not np.isfinite(Fi[j]):
                    return False, k + 1, Z, rate
                F[i, j] = Fi[j]
        G = _radau_mix(RADAU_TI, F)
        for j in range(n):
            br[j] = G[0, j] - Mr * W[0, j]
            bc[j] = (G[1, j] + 1j * G[2, j]) - Mc * (W[1, j] + 1j * W[2, j])
        dr = _radau_solve(LUr, pr, br)
        dc = _radau_solve(LUc, pc, bc)
        dW_norm = 0.0
        for j in range(n):
            W[0, j] += dr[j].real
            W[1, j] += dc[j].real
            W[2, j] += dc[j].imag
            dW_norm += ((dr[j].real / scale[j]) ** 2 + (dc[j].real / scale[j]) ** 2
                        + (dc[j].imag / scale[j]) ** 2)
        dW_norm = (dW_norm / max(3 * n, 1)) ** 0.5
        if dW_norm_old >= 0.0:
            rate = dW_norm / dW_norm_old
        if rate >= 0.0 and (rate >= 1.0 or
                            rate ** (RADAU_NEWTON_MAXITER - k) / (1.0 - rate) * dW_norm > tol):
            return False, k + 1, Z, rate     # W moved on, but Z is the last iterate's
        Z = _radau_mix(RADAU_T, W)
        if dW_norm == 0.0 or (rate >= 0.0 and rate / (1.0 - rate) * dW_norm < tol):
            return True, k + 1, Z, rate
        dW_norm_old = dW_norm
    return False, RADAU_NEWTON_MAXITER, Z, rate


def _radau_start(core, S, K, y, f, J, P, t_bound, top, rtol, atol, max_step):
    """Begin at (S[0], y): dz/dt, the margin, the Jacobian and, unless S[2] > 0 is
    given, the first step as scipy's ``select_initial_step`` chooses it (order 3)."""
    n = y.size
    t0 = S[0]
    dz, _, mg = _radau_f(core, t0, y, P, top, K)
    for k in range(n):
        f[k] = dz[k]
    S[1] = t0
    S[3] = -1.0
    S[4] = -1.0
    S[5] = mg
    length = t_bound - t0
    if S[2] <= 0.0 and length > 0.0:
        scale = np.empty(n)
        for k in range(n):
            scale[k] = atol + abs(y[k]) * rtol
        d0 = _radau_rms(y, scale)
        d1 = _radau_rms(f, scale)
        h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
        h0 = min(h0, length)
        f1 = _radau_f(core, t0 + h0, _radau_axpy(h0, f, y), P, top, K)[0]
        d2 = _radau_rms(_radau_axpy(-1.0, f, f1), scale) / h0
        if d1 <= 1e-15 and d2 <= 1e-15:
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / max(d1, d2)) ** 0.25
        S[2] = min(100.0 * h0, h1, length, max_step)
    if n:
        _radau_jac(core, t0, y, f, P, top, K, J)
    K[5] = 0


def _radau_record(core, G, X, YG, MG, K, y, y_old, Q, t, t_new, h, P, top):
    """Record the output times of `G` in (t, t_new], the step just accepted, from its
    dense output: the states into the rows of `X` (K[6] of them so far), the loop's
    signals and margin there (``core``'s second and third values) into `YG` and `MG`."""
    while K[6] < G.size and G[K[6]] <= t_new:
        # at the step's end, the step's own value (the dense output equals it but
        # for rounding)
        xg = y.copy() if G[K[6]] == t_new else _radau_dense(Q, y_old, (G[K[6]] - t) / h)
        _, yg, mg_g = core(min(G[K[6]], top), xg, P)
        X[K[6]] = xg
        YG[K[6]] = yg
        MG[K[6]] = mg_g
        K[6] += 1


def _radau_crossing(core, Q, y_old, t, h, t_new, P, top, K):
    """The margin's crossing inside the step [t, t_new] that ended outside, by bisection
    on its dense output to RADAU_CROSSING_ULPS ulps; the bracket's far end is kept,
    where the margin is <= 0 (the driver's boundary rule, driver.outside)."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _radau_f(core, t + mid * h, _radau_dense(Q, y_old, mid), P, top, K)[2] > 0.0:
            lo = mid
        else:
            hi = mid
        if (hi - lo) * h <= RADAU_CROSSING_ULPS * RADAU_EPS * max(abs(t_new), 1.0):
            break
    return t + hi * h


def radau_advance(core, S, K, y, y_old, f, J, Q, P, G, X, YG, MG, t_bound, top, rtol, atol,
                  max_step, steps_left, watched):
    """Take accepted steps until t = t_bound, an exit, a failure or `steps_left` steps.

    A state from :func:`radau_state` is begun first. The output times `G`
    (increasing, inside the run) that a step passes are recorded from its
    dense output into the rows of `X`, K[6] of them so far, with the loop's
    signals and margin there (``core``'s second and third values) in the rows
    of `YG` and in `MG`. Returns
    RADAU_TARGET, RADAU_EXIT (S[6] the exit time, the state there is the
    dense output's), RADAU_FAILED or RADAU_PAUSE (steps_left used: the
    caller checks its budgets and calls again).
    """
    n = y.size
    if K[5] < 0:
        _radau_start(core, S, K, y, f, J, P, t_bound, top, rtol, atol, max_step)
    newton_tol = max(10.0 * RADAU_EPS / rtol, min(0.03, rtol ** 0.5))
    taken = 0
    LUr, pr = _radau_lu(1.0, J)         # placeholders: factored again before the first use
    LUc, pc = LUr, pr
    lu_h = 0.0
    scale = np.empty(n)
    Z0 = np.zeros((3, n))
    while S[0] < t_bound:
        if taken >= steps_left:
            return RADAU_PAUSE
        t = S[0]
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        h_abs = min(max(S[2], min_step), max_step)
        rejected = False
        accepted = False
        error_norm = 0.0
        safety = 0.9
        n_iter = 0
        rate = -1.0
        Z = Z0
        t_new = t
        h = h_abs
        while not accepted:
            if h_abs < min_step:
                return RADAU_FAILED
            t_new = t + h_abs
            if t_new > t_bound:
                t_new = t_bound
            h = t_new - t
            h_abs = abs(h)
            for i in range(3):          # extrapolate the previous step's polynomial
                if K[5] == 1:
                    yi = _radau_dense(Q, y_old, (t + h * RADAU_C[i] - S[1]) / S[8])
                    for k in range(n):
                        Z0[i, k] = yi[k] - y[k]
                else:
                    for k in range(n):
                        Z0[i, k] = 0.0
            for k in range(n):
                scale[k] = atol + abs(y[k]) * rtol
            converged = False
            while not converged:
                if h != lu_h:
                    lu_h = h
                    LUr, pr = _radau_lu(RADAU_MU_REAL / h, J)
                    LUc, pc = _radau_lu(RADAU_MU_COMPLEX / h, J)
                    K[3] += 2
                converged, n_iter, Z, rate = _radau_newton(core, t, y, h, Z0, scale, newton_tol,
                                                           LUr, pr, LUc, pc, P, top, K)
                if not converged:
                    if K[4] == 1:
                        break
                    _radau_jac(core, t, y, f, P, top, K, J)
                    lu_h = 0.0
            if not converged:
                h_abs *= 0.5
                lu_h = 0.0
                continue
            err = _radau_error(LUr, pr, f, Z, h)
            for k in range(n):
                scale[k] = atol + max(abs(y[k]), abs(y[k] + Z[2, k])) * rtol
            error_norm = _radau_rms(err, scale)
            safety = 0.9 * (2 * RADAU_NEWTON_MAXITER + 1) / (2 * RADAU_NEWTON_MAXITER + n_iter)
            if rejected and error_norm > 1.0:
                f_try = _radau_f(core, t, _radau_axpy(1.0, err, y), P, top, K)[0]
                err = _radau_error(LUr, pr, f_try, Z, h)
                error_norm = _radau_rms(err, scale)
            if error_norm > 1.0:
                factor = _radau_predict(h_abs, S[3], error_norm, S[4])
                h_abs *= max(RADAU_MIN_FACTOR, safety * factor)
                lu_h = 0.0
                rejected = True
            else:
                accepted = True
        recompute_jac = n_iter > 2 and rate > 1e-3
        factor = min(RADAU_MAX_FACTOR, safety * _radau_predict(h_abs, S[3], error_norm, S[4]))
        if not recompute_jac and factor < 1.2:
            factor = 1.0
        else:
            lu_h = 0.0
        y_new = _radau_axpy(1.0, Z[2], y)
        dz, _, mg = _radau_f(core, t_new, y_new, P, top, K)
        # the step is accepted: the state arrays move on together
        Qn = _radau_mix(RADAU_PT, Z)
        for k in range(n):
            y_old[k] = y[k]
            y[k] = y_new[k]
            f[k] = dz[k]
            for i in range(3):
                Q[i, k] = Qn[i, k]
        S[1] = t
        S[0] = t_new
        S[8] = h
        _radau_record(core, G, X, YG, MG, K, y, y_old, Q, t, t_new, h, P, top)
        S[3] = h_abs
        S[4] = error_norm
        S[2] = h_abs * factor
        K[0] += 1
        K[5] = 1
        taken += 1
        if recompute_jac:
            _radau_jac(core, t_new, y, f, P, top, K, J)
        else:
            K[4] = 0
        S[5] = mg
        if watched and not mg > 0.0:
            S[6] = _radau_crossing(core, Q, y_old, t, h, t_new, P, top, K)
            S[7] = mg
            return RADAU_EXIT
    return RADAU_TARGET


def helpers() -> dict:
    """The integrator's functions by name, :func:`radau_advance` aside (registered with
    numba as they are, for it to call)."""
    return {k: v for k, v in globals().items() if k.startswith("_radau_") and callable(v)}


def core_signature(types):
    """The one signature of a loop's compiled core, ``(t, z, P) -> (dz/dt, y, margin)``,
    in numba's `types`: what :func:`radau_advance` takes it as."""
    vec = types.float64[::1]
    return types.Tuple((vec, vec, types.float64))(types.float64, vec, vec)


def radau_state(t0: float, y0: np.ndarray, first_step: float = 0.0) -> tuple:
    """The state arrays ``(S, K, y, y_old, f, J, Q)`` of a run from (t0, y0), to be begun
    by the first :func:`radau_advance` (``first_step`` 0: chosen there)."""
    n = y0.size
    S = np.zeros(9)
    S[0], S[1], S[2] = t0, t0, first_step
    K = np.zeros(7, dtype=np.int64)
    K[5] = -1
    y = np.array(y0, dtype=float)
    return S, K, y, y.copy(), np.zeros(n), np.zeros((n, n)), np.zeros((3, n))


def grid_arrays(G: np.ndarray, nx: int, ny: int) -> tuple:
    """``(X, YG, MG)`` that :func:`radau_advance` records the output times `G` into."""
    return np.zeros((G.size, nx)), np.zeros((G.size, ny)), np.zeros(G.size)
