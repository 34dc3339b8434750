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
    """One agent's trust factors, keyed by barrier identity (``v``, ``omega``, ``d/<t>/<k>``).

    ``update: paper`` is (45)/(48) as written. ``update: smoothed`` (the default) keeps the
    same rule but low-passes each barrier's prediction error, limits each step's factor to
    [1 - fall_rate dt, 1 + rate dt], keeps a barrier "actively enforced" for ``release_s``
    after it last engaged, and limits the applied aggregate's change per step the same way, so
    that noise and barriers engaging or releasing cannot make psi jump up (docs/method.md).
    """

    def __init__(self, config: TrustConfig, team_size: int, dt: float = 0.01) -> None:
        self.config = config
        others = max(1.0, team_size - 1.0)
        self.psi_max = max(config.psi_max if config.psi_max is not None else others, config.psi_min)
        init = config.initial if config.initial is not None else others
        self.initial = min(max(init, config.psi_min), self.psi_max)
        self._sign = -1.0 if config.sign == "decreasing" else 1.0
        self.smoothed = config.update == "smoothed"
        self.dt = float(dt)
        self._beta = self.dt / (config.error_filter_s + self.dt)
        self._rise = config.rate_per_s * self.dt
        self._fall = min(config.fall_rate_per_s * self.dt, 0.99)
        self._release = round(config.release_s / self.dt)
        self.reset()

    def reset(self) -> None:
        self.psi: dict[str, float] = {}
        self._predicted: dict[str, float] = {}
        self._error: dict[str, float] = {}
        self._idle: dict[str, int] = {}
        self._applied: float | None = None

    def tau(self, error: float, kind: str) -> float:
        """tau(e): bounded by tau_max, zero at zero, sign per ``config.sign``."""
        scale = self.config.error_scale[kind]
        return self._sign * self.config.tau_max * math.tanh(error / scale)

    def _clamp(self, psi: float) -> float:
        return min(max(psi, self.config.psi_min), self.psi_max)

    def _factor(self, key: str, kind: str, error: float) -> float:
        if not self.smoothed:
            return 1.0 + self.tau(error, kind)
        e = self._error.get(key, 0.0)
        e += self._beta * (error - e)
        self._error[key] = e
        return 1.0 + min(max(self.tau(e, kind), -self._fall), self._rise)

    def aggregate(
        self, barriers: Sequence[Barrier], engaged: Sequence[bool]
    ) -> tuple[float, dict[str, float]]:
        """psi[k] (45) and each barrier's psi(h)[k]; then psi(h)[k+1] by (48) for the actively
        enforced barriers, from their prediction errors."""
        if not self.config.enabled:
            return 1.0, {b.key: 1.0 for b in barriers}
        present = {b.key for b in barriers}
        self.psi = {k: v for k, v in self.psi.items() if k in present}
        self._error = {k: v for k, v in self._error.items() if k in present}
        used = {b.key: self.psi.get(b.key, self.initial) for b in barriers}
        active = []
        for b, on in zip(barriers, engaged, strict=True):
            idle = 0 if on else self._idle.get(b.key, self._release + 1) + 1
            self._idle[b.key] = idle
            enforcing = idle <= self._release if self.smoothed else bool(on)
            active.append(enforcing)
            psi = used[b.key]
            if enforcing and b.key in self._predicted:
                err = self._predicted[b.key] - b.h
                psi = self._clamp(self._factor(b.key, b.kind, err) * psi)
            self.psi[b.key] = psi
        self._idle = {k: v for k, v in self._idle.items() if k in present}
        pool = [used[b.key] for b, on in zip(barriers, active, strict=True) if on]
        if not pool:
            pool = list(used.values())
        agg = self._clamp(float(np.mean(pool)) if pool else self.initial)
        if self.smoothed and self._applied is not None:
            lo, hi = self._applied * (1.0 - self._fall), self._applied * (1.0 + self._rise)
            agg = min(max(agg, lo), hi)
        self._applied = agg
        return agg, used

    def predict(self, barriers: Iterable[Barrier], u_applied: np.ndarray, dt: float) -> None:
        """Store h_hat[k+1] by (46)/(47) from this step's barriers and applied input."""
        if self.config.enabled:
            self._predicted = {b.key: b.predicted_next(u_applied, dt) for b in barriers}


def apply_trust(
    u_bar: np.ndarray,
    u_nom: np.ndarray,
    psi: float,
    apply_to: str,
    previous_correction: np.ndarray | None = None,
) -> np.ndarray:
    """The input under trust psi, eq. (49) and its readings (``TrustConfig.apply_to``):

    - ``input``: u = u_bar / psi (49);
    - ``correction``: u = u_nom + (u_bar - u_nom) / psi;
    - ``increment``: u = u_nom + c, c = c_prev + ((u_bar - u_nom) - c_prev) / psi, with c_prev
      the agent's own correction of the last step: each step it takes 1/psi of the change its
      QP asks for, trusting the team for the rest. The fixed point is u = u_bar whatever psi.
      The controller passes its nominal share u_nom / psi as ``u_nom`` (and solves the QP
      around it), so that without an active barrier the input is u_nom / psi as in (49).
    """
    if apply_to == "correction":
        return u_nom + (u_bar - u_nom) / psi
    if apply_to == "increment":
        c_prev = np.zeros_like(u_bar) if previous_correction is None else previous_correction
        return u_nom + c_prev + ((u_bar - u_nom) - c_prev) / psi
    return u_bar / psi
