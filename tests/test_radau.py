"""The compiled loop's Radau IIA integrator (bmppc_control.simulation.compiled._radau), checked
on its own.

The method's constants against the Butcher tableau written here, and the
integrator itself (run as plain Python on a hand-written ``core``: the same
code numba compiles once for every loop) against exact solutions.
"""

import functools

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from bmppc_control.simulation.compiled import _radau

S6 = np.sqrt(6.0)
# Radau IIA, three stages (Hairer and Wanner, Table IV.5.6)
A = np.array([
    [(88 - 7 * S6) / 360, (296 - 169 * S6) / 1800, (-2 + 3 * S6) / 225],
    [(296 + 169 * S6) / 1800, (88 + 7 * S6) / 360, (-2 - 3 * S6) / 225],
    [(16 - S6) / 36, (16 + S6) / 36, 1 / 9],
])
NODES = np.array([(4 - S6) / 10, (4 + S6) / 10, 1.0])


def test_constants_diagonalize_the_inverse_tableau():
    assert np.allclose(_radau.RADAU_C, NODES)
    assert np.allclose(_radau.RADAU_TI @ _radau.RADAU_T, np.eye(3), atol=1e-12)
    D = _radau.RADAU_TI @ np.linalg.inv(A) @ _radau.RADAU_T
    mu = _radau.RADAU_MU_COMPLEX
    expected = np.array([[_radau.RADAU_MU_REAL, 0, 0],
                         [0, mu.real, -mu.imag],
                         [0, mu.imag, mu.real]])
    assert np.allclose(D, expected, atol=1e-9)
    # the eigenvalues of A^-1
    assert np.allclose(sorted(np.linalg.eigvals(np.linalg.inv(A)), key=np.imag),
                       sorted([mu.conjugate(), _radau.RADAU_MU_REAL, mu], key=np.imag))


def test_dense_output_passes_through_the_stages():
    # y(t_old + s h) - y_old = sum_k Q_k s^(k+1) with Q = P^T Z: equals Z_i at s = c_i
    V = NODES[:, None] ** np.arange(1, 4)
    assert np.allclose(V @ _radau.RADAU_P.T, np.eye(3), atol=1e-12)


def _integrator(core):
    """The kernel as plain Python (numba's compiled form runs the same code), bound to
    `core`."""
    return functools.partial(_radau.radau_advance, core)


def _no_grid(n):
    G = np.zeros(0)
    return (G, *_radau.grid_arrays(G, n, n))


def _run(advance, y0, t_end, rtol, atol, watched=False):
    state = _radau.radau_state(0.0, np.asarray(y0, dtype=float))
    code = advance(*state, np.zeros(0), *_no_grid(state[2].size), t_end, t_end, rtol, atol,
                   np.inf, 10**6, watched)
    return state, [code]


@pytest.mark.parametrize("rtol", [1e-6, 1e-9])
def test_stiff_linear_system_matches_the_matrix_exponential(rtol):
    M = np.array([[-1000.0, 1.0, 0.0], [0.0, -1.0, 5.0], [0.0, -5.0, -0.1]])
    advance = _integrator(lambda t, z, P: (M @ z, z.copy(), 1.0))
    y0 = np.array([1.0, 1.0, 0.0])
    (S, K, y, *_), codes = _run(advance, y0, 10.0, rtol, rtol * 1e-2)
    assert codes == [_radau.RADAU_TARGET] and S[0] == 10.0
    exact = expm(M * 10.0) @ y0
    assert np.max(np.abs(y - exact)) < 1e3 * rtol * 1e-2
    # the step strategy is scipy's Radau's: about as many steps (an explicit method
    # would need h < 2e-3, 5000 steps)
    ref = solve_ivp(lambda t, z: M @ z, (0, 10), y0, method="Radau", rtol=rtol,
                    atol=rtol * 1e-2)
    assert abs(K[0] - (ref.t.size - 1)) <= 0.1 * ref.t.size


def test_output_times_are_recorded_from_the_dense_output():
    M = np.array([[0.0, 1.0], [-1.0, 0.0]])          # a rotation: y = (cos t, -sin t)
    advance = _integrator(lambda t, z, P: (M @ z, np.array([t, z[0], z[1]]), 1.0 - z[0] ** 2))
    state = _radau.radau_state(0.0, np.array([1.0, 0.0]))
    G = np.linspace(0.005, 5.995, 600)                # more output times than steps
    X, YG, MG = (np.full(shape, np.nan) for shape in ((G.size, 2), (G.size, 3), G.size))
    assert advance(*state, np.zeros(0), G, X, YG, MG, 6.0, 6.0, 1e-10, 1e-12, np.inf, 10**6,
                   False) == _radau.RADAU_TARGET
    S, K = state[0], state[1]
    assert S[0] == 6.0 and K[6] == G.size and K[0] < G.size
    np.testing.assert_allclose(X, np.column_stack([np.cos(G), -np.sin(G)]), atol=1e-8)
    # the signals and margin there are the core's at (t, x(t))
    np.testing.assert_allclose(YG, np.column_stack([G, np.cos(G), -np.sin(G)]), atol=1e-8)
    np.testing.assert_allclose(MG, 1.0 - np.cos(G) ** 2, atol=1e-8)


def test_the_margin_crossing_is_located_inside_a_step():
    # z' = z, z(0) = 1; margin 1 - z / e crosses zero at t = 1 exactly
    advance = _integrator(lambda t, z, P: (z.copy(), z.copy(), 1.0 - z[0] / np.e))
    (S, *_), codes = _run(advance, [1.0], 3.0, 1e-10, 1e-12, watched=True)
    assert codes == [_radau.RADAU_EXIT]
    assert abs(S[6] - 1.0) < 1e-8
    assert S[7] <= 0.0                                # the step ended past the crossing


def test_a_margin_that_stays_positive_is_a_hold_however_small():
    # margin = 1e-12 from t = 0.5 on: inside the funnel, so no exit
    def core(t, z, P):
        return np.array([1.0]), z.copy(), 1.0 if t < 0.5 else 1e-12
    (S, *_), codes = _run(_integrator(core), [0.0], 2.0, 1e-6, 1e-8, watched=True)
    assert codes == [_radau.RADAU_TARGET] and S[0] == 2.0


def test_a_margin_that_jumps_out_is_located_at_the_jump():
    # margin -1e-12 from t = 0.5 on: the exit is the first instant with a margin <= 0,
    # within a few ulps of 0.5, never a point just before the jump (still inside)
    def core(t, z, P):
        return np.array([1.0]), z.copy(), 1.0 if t < 0.5 else -1e-12
    (S, *_), codes = _run(_integrator(core), [0.0], 2.0, 1e-6, 1e-8, watched=True)
    assert codes == [_radau.RADAU_EXIT]
    assert 0.5 <= S[6] <= 0.5 + 8 * np.finfo(float).eps and S[7] <= 0.0


def test_steps_left_pauses_and_the_run_goes_on_unchanged():
    M = np.array([[-2.0, 1.0], [0.0, -50.0]])
    advance = _integrator(lambda t, z, P: (M @ z, z.copy(), 1.0))
    y0 = np.array([1.0, 1.0])
    (S1, K1, y1, *_), _ = _run(advance, y0, 5.0, 1e-8, 1e-10)
    state = _radau.radau_state(0.0, y0)
    codes = []
    while not codes or codes[-1] == _radau.RADAU_PAUSE:
        codes.append(advance(*state, np.zeros(0), *_no_grid(2), 5.0, 5.0, 1e-8, 1e-10,
                             np.inf, 3, False))
    assert codes[-1] == _radau.RADAU_TARGET and len(codes) > 2
    assert state[0][0] == 5.0 and np.allclose(state[2], y1, rtol=1e-6, atol=1e-12)
