"""Dynamic trust in the team, section IV-E, eqs. (45)-(49).

Per barrier h: psi(h)[k+1] = (1 + tau(h_hat[k] - h[k])) psi(h)[k]  (48), with h_hat the
predictive barrier value (46)/(47) made one step earlier with the QP's safe input u_bar (or the
applied input u_bar/psi, ``predict_with: applied``; see docs/method.md).
The aggregate psi[k] is the mean over the barriers robot i is actively enforcing (45), and
the agent applies u = u_bar / psi (49).

Which barriers are "actively enforcing"? We read it as the barriers that shape the input this
step: those whose constraint the nominal input would violate (``engaged``). Only they carry
information about how the team reacts, so only their trust is updated; a barrier far from its
boundary keeps its trust unchanged (otherwise sensor noise on a distant obstacle would random-
walk psi). With no barrier engaged, psi is the mean over all present barriers. A barrier that
disappears (its obstacle left view) is forgotten and starts from the initial trust when it is
instantiated again.

Sign of tau. The error e = h_hat - h is positive when the system turned out *less* safe than
predicted; the text wants trust to fall then and rise when it is safer than predicted, i.e.
tau(e) < 0 for e > 0 and tau(e) > 0 for e < 0. Such a tau is non-*increasing*, whereas the
text also calls it "non-decreasing": the two properties contradict each other (apart from
tau = 0). We keep the sign rule, which carries the intent of Remark 4 (``sign: decreasing``):
tau(e) = -tau_max tanh(e / scale). ``sign: paper_nondecreasing`` flips it, for study.
|tau| < tau_max < 1 keeps 1 + tau > 0, and psi is clamped to [psi_min, psi_max].
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from cotransport_agent.barrier import Barrier
from cotransport_agent.config import TrustConfig


class TrustBank:
    """One agent's trust factors, keyed by barrier identity (``v``, ``omega``, ``d/<t>/<k>``)."""

    def __init__(self, config: TrustConfig, team_size: int) -> None:
        self.config = config
        init = config.initial if config.initial is not None else max(1.0, team_size - 1.0)
        self.initial = min(max(init, config.psi_min), config.psi_max)
        self._sign = -1.0 if config.sign == "decreasing" else 1.0
        self.reset()

    def reset(self) -> None:
        self.psi: dict[str, float] = {}
        self._predicted: dict[str, float] = {}

    def tau(self, error: float, kind: str) -> float:
        """tau(e): bounded by tau_max, zero at zero, sign per ``config.sign``."""
        scale = self.config.error_scale[kind]
        return self._sign * self.config.tau_max * math.tanh(error / scale)

    def _clamp(self, psi: float) -> float:
        return min(max(psi, self.config.psi_min), self.config.psi_max)

    def aggregate(
        self, barriers: Sequence[Barrier], engaged: Sequence[bool]
    ) -> tuple[float, dict[str, float]]:
        """psi[k] (45) and each barrier's psi(h)[k]; then psi(h)[k+1] by (48) for the engaged
        barriers, from their prediction errors."""
        if not self.config.enabled:
            return 1.0, {b.key: 1.0 for b in barriers}
        present = {b.key for b in barriers}
        self.psi = {k: v for k, v in self.psi.items() if k in present}
        used = {b.key: self.psi.get(b.key, self.initial) for b in barriers}
        for b, on in zip(barriers, engaged, strict=True):
            psi = used[b.key]
            if on and b.key in self._predicted:
                err = self._predicted[b.key] - b.h
                psi = self._clamp((1.0 + self.tau(err, b.kind)) * psi)
            self.psi[b.key] = psi
        pool = [used[b.key] for b, on in zip(barriers, engaged, strict=True) if on]
        if not pool:
            pool = list(used.values())
        agg = float(np.mean(pool)) if pool else self.initial
        return self._clamp(agg), used

    def predict(self, barriers: Iterable[Barrier], u_applied: np.ndarray, dt: float) -> None:
        """Store h_hat[k+1] by (46)/(47) from this step's barriers and applied input."""
        if self.config.enabled:
            self._predicted = {b.key: b.predicted_next(u_applied, dt) for b in barriers}


def apply_trust(u_bar: np.ndarray, u_nom: np.ndarray, psi: float, apply_to: str) -> np.ndarray:
    """u = u_bar / psi (49), or u_nom + (u_bar - u_nom) / psi for ``apply_to="correction"``."""
    if apply_to == "correction":
        return u_nom + (u_bar - u_nom) / psi
    return u_bar / psi
