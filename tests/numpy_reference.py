"""Independent NumPy oracles for the tests, written from the paper and NOTES.md.

Nothing here imports jaxsense: the hat functions are the paper's formula (section 4),
the shaping functions are the paper's printed piecewise cubics (section 2.1), and every
matrix is a dense quadrature `Phi diag(w f) Phi^T`, so an indexing or orientation slip
in the library's banded assembly cannot be repeated here.
"""

from __future__ import annotations

import numpy as np


def gauss_rule(n_elements: int, length: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre points and weights on a uniform mesh, flattened."""
    tau, w = np.polynomial.legendre.leggauss(order)
    h = length / n_elements
    left = np.arange(n_elements)[:, None] * h
    points = left + 0.5 * h * (1.0 + tau)[None, :]
    weights = np.broadcast_to(0.5 * h * w, points.shape)
    return points.ravel(), weights.ravel().copy()


def hats(n_elements: int, length: float, x: np.ndarray) -> np.ndarray:
    """`phi_i(x) = max(0, 1 - |n x / l - i|)` for the interior nodes: shape `(n-1, len(x))`."""
    i = np.arange(1, n_elements)[:, None]
    return np.maximum(0.0, 1.0 - np.abs(n_elements * np.asarray(x)[None, :] / length - i))


def hat_slopes(n_elements: int, length: float, x: np.ndarray) -> np.ndarray:
    """`phi_i'(x)` at points strictly inside elements: shape `(n-1, len(x))`."""
    i = np.arange(1, n_elements)[:, None]
    u = n_elements * np.asarray(x)[None, :] / length - i
    inside = np.abs(u) < 1.0
    return np.where(inside, -np.sign(u) * n_elements / length, 0.0)


def tridiag(n: int, sub: float, diag: float, sup: float) -> np.ndarray:
    return (
        np.diag(np.full(n, diag))
        + np.diag(np.full(n - 1, sub), -1)
        + np.diag(np.full(n - 1, sup), 1)
    )


def weighted_mass(n_elements: int, length: float, order: int, kappa) -> np.ndarray:
    """Dense `W_ij = sum_q w_q kappa(x_q) phi_i(x_q) phi_j(x_q)`."""
    x, w = gauss_rule(n_elements, length, order)
    phi = hats(n_elements, length, x)
    return (phi * (w * kappa(x))[None, :]) @ phi.T


def load(n_elements: int, length: float, order: int, f) -> np.ndarray:
    """`b_i = sum_q w_q f(x_q) phi_i(x_q)`."""
    x, w = gauss_rule(n_elements, length, order)
    return hats(n_elements, length, x) @ (w * f(x))


def paper_box(xi, s, dxi):
    """The paper's printed `c(xi; s)` (section 2.1), case by case with `xi_l`, `xi_r`."""
    xi = np.asarray(xi, dtype=float)
    xr = (xi - s - 0.6 * dxi) / (0.4 * dxi)
    xl = (xi - s + 0.6 * dxi) / (0.4 * dxi)
    flat = (xi >= s - 0.6 * dxi) & (xi <= s + 0.6 * dxi)
    left = (xi >= s - dxi) & (xi < s - 0.6 * dxi)
    right = (xi > s + 0.6 * dxi) & (xi <= s + dxi)
    return np.select(
        [flat, left, right],
        [np.ones_like(xi), 1 - 3 * xl**2 - 2 * xl**3, 1 - 3 * xr**2 + 2 * xr**3],
        0.0,
    )


def paper_box_ds(xi, s, dxi):
    """`∂c/∂s` of `paper_box`, derived by hand (chain rule on each cubic ramp)."""
    xi = np.asarray(xi, dtype=float)
    xr = (xi - s - 0.6 * dxi) / (0.4 * dxi)
    xl = (xi - s + 0.6 * dxi) / (0.4 * dxi)
    dx_ds = -1.0 / (0.4 * dxi)  # both xi_l and xi_r decrease with s
    left = (xi >= s - dxi) & (xi < s - 0.6 * dxi)
    right = (xi > s + 0.6 * dxi) & (xi <= s + dxi)
    return np.select(
        [left, right],
        [(-6 * xl - 6 * xl**2) * dx_ds, (-6 * xr + 6 * xr**2) * dx_ds],
        0.0,
    )


def noise_profile(xi, s, dxi, sigma_min, sigma_max):
    """The continuous reading of `d` (NOTES item 2): the quartic over the whole support."""
    big_xi = np.abs(np.asarray(xi, dtype=float) - s) / dxi
    quartic = (
        sigma_min + 2 * (sigma_max - sigma_min) * big_xi**2 - (sigma_max - sigma_min) * big_xi**4
    )
    return np.where(big_xi <= 1.0, quartic, sigma_max)


def observer_gain(n_elements, length, order, positions, dxi) -> np.ndarray:
    """`Q_ij = sum_k ∫ c_k^2 phi_i phi_j` with the composite Gauss rule of `order`."""
    return weighted_mass(
        n_elements,
        length,
        order,
        lambda x: sum(paper_box(x, s, dxi) ** 2 for s in positions),
    )


def observer_gain_exact(n_elements, length, positions, dxi) -> np.ndarray:
    """`Q` integrated exactly: every element is split at the breakpoints of every `c_k`.

    On each piece `c^2 phi_i phi_j` is a polynomial of degree 8, so 6 Gauss points per
    piece integrate it to rounding.
    """
    h = length / n_elements
    cuts = [s + f * dxi for s in positions for f in (-1.0, -0.6, 0.6, 1.0)]
    edges = np.unique(np.concatenate([np.arange(n_elements + 1) * h, cuts]))
    edges = edges[(edges >= 0) & (edges <= length)]
    tau, w = np.polynomial.legendre.leggauss(6)
    a, b = edges[:-1, None], edges[1:, None]
    x = (0.5 * (a + b) + 0.5 * (b - a) * tau[None, :]).ravel()
    weights = (0.5 * (b - a) * w[None, :]).ravel()
    kappa = sum(paper_box(x, s, dxi) ** 2 for s in positions)
    phi = hats(n_elements, length, x)
    return (phi * (weights * kappa)[None, :]) @ phi.T


def system_matrices(n_elements, length, a1, a2, a3):
    """Dense `M`, `K`, `G` (orientation of NOTES item 1) and `A = -a1 K - a2 G - a3 M`."""
    h = length / n_elements
    n = n_elements - 1
    mass = h / 6 * tridiag(n, 1, 4, 1)
    stiffness = tridiag(n, -1, 2, -1) / h
    advection = 0.5 * tridiag(n, -1, 0, 1)
    return mass, stiffness, advection, -a1 * stiffness - a2 * advection - a3 * mass
