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

import functools
from dataclasses import dataclass, field

import numba
import numpy as np

from cotransport_agent.barrier import as_barrier_set

_TINY = 1e-12


@dataclass(frozen=True, slots=True)
class EcbfGains:
    lambda1: float
    lambda2: float
    k: tuple[float, float] = field(init=False)
    """K = [k0, k1] = [lambda1 lambda2, -(lambda1 + lambda2)]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", (self.lambda1 * self.lambda2, -(self.lambda1 + self.lambda2)))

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


def constraint_rows(barriers, gains: dict[str, EcbfGains], g, u_nom, memo: dict | None = None):
    """Rows A u >= b of the QP (43) for ``barriers`` (a :class:`~cotransport_agent.barrier.
    BarrierSet` or a list of barriers, Lie derivatives from barrier.py): h_v, h_omega by alpha
    (relative degree 1), h_d by the ECBF bound with poles placed by (44) when the barrier first
    appears (``gains`` is the cache by barrier key: pruned to the live barriers and extended in
    place). ``g`` holds c1, c2, pole_limit, pole_rule, alpha_v, alpha_omega (FollowerGains).
    Also returns each row's ECBF gains (k0, k1), zero for relative degree 1. ``memo`` (a
    dict the caller keeps) skips rebuilding the gains matrix while the layout (the very same
    ``keys`` object) and the cache are unchanged."""
    bs = as_barrier_set(barriers)
    n = len(bs)
    keys, kinds = bs.keys, bs.kinds
    d_rows, is_d, alpha = _layout(kinds, g.alpha_v, g.alpha_omega)
    if (
        memo is not None
        and memo.get("keys") is keys
        and memo.get("gains") is gains
        and memo.get("size") == len(gains)
    ):
        k = memo["k"]
        return bs.lg.copy(), _bounds(k, bs.h, bs.lf, bs.lf2, is_d, alpha), k
    got = [gains.get(keys[i]) for i in d_rows]
    if len(gains) != len(d_rows) or any(gain is None for gain in got):
        for key in gains.keys() - set(keys):
            del gains[key]
        top = bs.top_derivative(u_nom)
        for j, i in enumerate(d_rows):
            if got[j] is None:
                got[j] = gains[keys[i]] = place_poles(
                    float(bs.h[i]),
                    float(bs.lf[i]),
                    float(top[i]),
                    g.c1,
                    g.c2,
                    g.pole_limit,
                    g.pole_rule,
                )
    k = np.zeros((n, 2))
    if got:
        k[d_rows] = np.array([gain.k for gain in got])
    k.flags.writeable = False
    if memo is not None:
        memo.update(keys=keys, gains=gains, size=len(gains), k=k)
    return bs.lg.copy(), _bounds(k, bs.h, bs.lf, bs.lf2, is_d, alpha), k


@numba.njit(cache=True)
def _bounds(k, h, lf, lf2, is_d, alpha):
    """b of A u >= b: -K eta - L_f^2 h for h_d (ECBF), -alpha h - L_f h otherwise."""
    b = np.empty(h.size)
    for i in range(h.size):
        if is_d[i]:
            b[i] = -k[i, 0] * h[i] - k[i, 1] * lf[i] - lf2[i]
        else:
            b[i] = -alpha[i] * h[i] - lf[i]
    return b


@functools.lru_cache(maxsize=256)
def _layout(kinds: tuple[str, ...], alpha_v: float, alpha_omega: float):
    """The rows of kind ``d``, as a list and as a mask, and each row's class-K gain alpha
    (zero for h_d) for a barrier layout (cached: a step's layout repeats)."""
    d_rows = [i for i, kind in enumerate(kinds) if kind == "d"]
    is_d = np.zeros(len(kinds), dtype=bool)
    is_d[d_rows] = True
    alpha = np.array([{"v": alpha_v, "omega": alpha_omega}.get(kind, 0.0) for kind in kinds])
    is_d.flags.writeable = alpha.flags.writeable = False
    return d_rows, is_d, alpha
