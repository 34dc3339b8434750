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

h_ddot is taken at the nominal input (Remark 2). The ``recursive`` rule is what makes y_1(z_0)
>= 0 and so h >= 0 forward invariant; the literal (44) is kept as an option. A ratio whose
denominator is not positive carries no constraint on the pole (the condition holds for any
lambda <= -c), and every pole is clamped to [-pole_limit, -c].
"""

from __future__ import annotations

from dataclasses import dataclass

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
