"""Segregation in a uniformly sheared column (Gray & Thornton 2005 type).

Column 0 < z < H, no-flux ends, omega = omega0 at t = 0, downward flux
q omega (1 - omega) with q constant (m/s), no diffusion: pure fines grow
from the bottom behind a front rising at q omega0, pure coarse from the top
behind a front falling at q (1 - omega0); they meet at t = H / q at height
omega0 H. With a constant diffusion D the steady state is the logistic
profile omega = 1 / (1 + exp(q (z - z0) / D)), z0 from the fines inventory.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq


def gray_thornton_fronts(t: float, height: float, q: float, omega0: float) -> tuple[float, float]:
    """Heights (m) of the lower (fines) and upper (coarse) fronts at time ``t`` (s)."""
    t = min(t, height / q)
    return q * omega0 * t, height - q * (1.0 - omega0) * t


def gray_thornton_profile(z: np.ndarray, t: float, height: float, q: float, omega0: float) -> np.ndarray:
    """The exact omega(z, t) (shocks, no diffusion)."""
    lower, upper = gray_thornton_fronts(t, height, q, omega0)
    z = np.asarray(z, dtype=float)
    out = np.full_like(z, omega0)
    out[z < lower] = 1.0
    out[z > upper] = 0.0
    if t >= height / q:
        out = np.where(z < omega0 * height, 1.0, 0.0)
    return out


def logistic_profile(z: np.ndarray, q: float, diffusion: float, z0: float) -> np.ndarray:
    """Steady omega(z) = 1 / (1 + exp(q (z - z0) / D))."""
    arg = np.clip(q * (np.asarray(z, dtype=float) - z0) / diffusion, -700.0, 700.0)
    return 1.0 / (1.0 + np.exp(arg))


def logistic_z0(height: float, q: float, diffusion: float, omega0: float) -> float:
    """z0 (m) such that the logistic profile holds omega0 * height of fines.

    The integral of the logistic profile over (0, H) is
    (D/q) ln[(1 + exp(q z0 / D)) / (1 + exp(q (z0 - H) / D))].
    """
    lam = diffusion / q

    def inventory(z0: float) -> float:
        return lam * (np.logaddexp(0.0, z0 / lam) - np.logaddexp(0.0, (z0 - height) / lam)) - omega0 * height

    # the root lies within a few lam of [0, H] unless omega0 is within e^-40 of 0 or 1: at a low
    # Peclet number (lam > H) it lies well outside [-H, 2H]
    return brentq(inventory, -height - 40.0 * lam, 2.0 * height + 40.0 * lam, xtol=1e-15 * height)
