"""Exponential CBF gains by pole placement at instantiation, section III-C and eq. (44).

For relative degree 2 the ECBF condition (16) reads h_ddot >= -K eta, eta = [h, h_dot] (42),
K = [k0, k1]. Closed-loop poles lambda_1, lambda_2 < 0 of F - G K (14)-(15) give the
characteristic polynomial s^2 + k1 s + k0 = (s - lambda_1)(s - lambda_2):
k0 = lambda_1 lambda_2, k1 = -(lambda_1 + lambda_2).

Pole selection (19), with y_0 = h, y_1 = y_0_dot - lambda_1 y_0 evaluated at the instantiation
state z_0 (the recursion (17) written with the poles' sign, so that (18) is the
Nguyen-Sreenath condition p_i >= -y_{i-1}_dot / y_{i-1} with p_i = -lambda_i):

- lambda_1 = min(h_dot/h, -c1)
- lambda_2 = min((h_ddot - lambda_1 h_dot) / (h_dot - lambda_1 h), -c2)   (``recursive``)
- lambda_2 = min(h_ddot / h_dot, -c2)                                    (``paper``, (44))

h_ddot is taken at the nominal input (Remark 2). lambda_1 = min(h_dot/h, -c1) makes
y_1(z_0) >= 0, hence h >= 0 along the closed loop, under either rule. What the literal (44)
breaks is (18) for i = 2: with it the nominal input can violate the ECBF constraint at the very
step the barrier is instantiated (e.g. h = 1, h_dot = -1, h_ddot = -10, c = (2, 4)); the
``recursive`` rule meets it. When a denominator is not positive (h <= 0 at instantiation, or
y_1(z_0) = 0 when the load rushes at a new obstacle) the ratio is not used and lambda = -c,
so feasibility at instantiation is not guaranteed there. Every pole is clamped to
[-pole_limit, -c] so that the gains stay finite; if h_dot/h < -pole_limit this gives up the
guarantee (y_1(z_0) < 0) in exchange for bounded inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_TINY = 1e-12


@dataclass(frozen=True, slots=True)
class EcbfGains:
    lambda1: float
    lambda2: float

    @property
    def k(self) -> tuple[float, float]:
        return (self.lambda1 * self.lambda2, -(self.lambda1 + self.lambda2))

    def bound(self, h: float, h_dot: float) -> float:
        """-K eta: the lower bound that h_ddot must meet."""
        k0, k1 = self.k
        return -k0 * h - k1 * h_dot


def _pole(num: float, den: float, c: float, limit: float) -> float:
    lam = -c
    if den > _TINY:
        lam = min(num / den, -c)
    return max(lam, -limit)


def place_poles(
    h: float, h_dot: float, h_ddot: float, c1: float, c2: float, limit: float, rule: str
) -> EcbfGains:
    """Poles at a barrier's instantiation from (h, h_dot, h_ddot(u_nom)) at z_0, eq. (44)."""
    lam1 = _pole(h_dot, h, c1, limit)
    if rule == "paper":
        # (44) literally: the ratio h_ddot/h_dot constrains the pole only when h_dot > 0.
        lam2 = _pole(h_ddot, h_dot, c2, limit)
    else:
        lam2 = _pole(h_ddot - lam1 * h_dot, h_dot - lam1 * h, c2, limit)
    return EcbfGains(lam1, lam2)


def constraint_rows(barriers, gains: dict[str, EcbfGains], g, u_nom):
    """Rows A u >= b of the QP (43) for ``barriers`` (Lie derivatives from barrier.py):
    h_v, h_omega by alpha (relative degree 1), h_d by the ECBF bound with poles placed by (44)
    when the barrier first appears (``gains`` is the cache by barrier key: pruned to the live
    barriers and extended in place). ``g`` holds c1, c2, pole_limit, pole_rule, alpha_v,
    alpha_omega (FollowerGains). Also returns each row's ECBF gains (k0, k1), zero for
    relative degree 1."""
    live = {b.key for b in barriers}
    for key in [k for k in gains if k not in live]:
        del gains[key]
    a = np.array([bar.lg for bar in barriers]).reshape(len(barriers), -1)
    b = np.empty(len(barriers))
    k = np.zeros((len(barriers), 2))
    for i, bar in enumerate(barriers):
        if bar.kind == "d":
            gain = gains.get(bar.key)
            if gain is None:
                gain = place_poles(
                    bar.h, bar.lf, bar.top_derivative(u_nom), g.c1, g.c2, g.pole_limit, g.pole_rule
                )
                gains[bar.key] = gain
            b[i] = gain.bound(bar.h, bar.lf) - bar.lf2
            k[i] = gain.k
        else:
            alpha = g.alpha_v if bar.kind == "v" else g.alpha_omega
            b[i] = -alpha * bar.h - bar.lf
    return a, b, k
