"""The spacecraft's output differential map derived symbolically with SymPy.

The benchmark's side-by-side reference for the JAX Jacobians: Newton–Euler dynamics written
independently, Lie derivatives by symbolic differentiation, Jacobians lambdified to NumPy
with common-subexpression elimination.
"""

import numpy as np
import sympy as sp


def output_map(order: int, outputs: int = 3):
    """Lambdified (C_R, F_a) of y = theta (outputs=3) or (theta, theta_dot) (outputs=6)."""
    th = sp.symbols("phi theta psi")
    dth = sp.symbols("dphi dtheta dpsi")
    us = sp.symbols("u1:5")
    fas = sp.symbols("fa1:5")
    phi, tht = th[0], th[1]
    b = sp.Matrix(
        [
            [1, 0, -sp.sin(tht)],
            [0, sp.cos(phi), sp.sin(phi) * sp.cos(tht)],
            [0, -sp.sin(phi), sp.cos(phi) * sp.cos(tht)],
        ]
    )
    inertia = sp.diag(1, 1, sp.Rational(4, 5))
    elevation = sp.asin(1 / sp.sqrt(3))
    az = [sp.pi / 4, 3 * sp.pi / 4, 5 * sp.pi / 4, 7 * sp.pi / 4]
    axes = sp.Matrix(
        [
            [sp.cos(elevation) * sp.cos(a) for a in az],
            [sp.cos(elevation) * sp.sin(a) for a in az],
            [sp.sin(elevation)] * 4,
        ]
    )
    w = b * sp.Matrix(dth)
    w_dot = inertia.inv() * (axes * (sp.Matrix(us) + sp.Matrix(fas)) - w.cross(inertia * w))
    b_dot = sum((b.diff(v) * d for v, d in zip(th, dth)), sp.zeros(3, 3))
    ddth = sp.simplify(b.inv()) * (w_dot - b_dot * sp.Matrix(dth))
    state = sp.Matrix([*th, *dth])
    field = sp.Matrix([*dth, *ddth])
    current = state[:outputs, :]
    rows = [current]
    for _ in range(order):
        current = current.jacobian(state) * field
        rows.append(current)
    y = sp.Matrix.vstack(*rows)
    args = (*th, *dth, *us, *fas)
    c = sp.lambdify(args, y.jacobian(state), "numpy", cse=True)
    fa = sp.lambdify(args, y.jacobian(fas), "numpy", cse=True)
    return c, fa


def evaluate(c, fa, xs, us):
    """Evaluate at each sample in a NumPy loop (what a SymPy-based tool does)."""
    zeros = (0.0,) * 4
    out_c, out_fa = [], []
    for x, u in zip(xs, us):
        args = (*x, *u, *zeros)
        out_c.append(np.asarray(c(*args), dtype=float))
        out_fa.append(np.asarray(fa(*args), dtype=float))
    return np.stack(out_c), np.stack(out_fa)
