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

import functools
import math
from collections.abc import Iterable, Sequence

import numba
import numpy as np

from cotransport_agent.barrier import Barrier, BarrierSet, as_barrier_set
from cotransport_agent.config import TrustConfig


class TrustBank:
    """One agent's trust factors, keyed by barrier identity (``v``, ``omega``, ``d/<t>/<k>``).

    ``update: paper`` is (45)/(48) as written. ``update: smoothed`` (the default) keeps the
    same rule but low-passes each barrier's prediction error, limits each step's factor to
    [1 - fall_rate dt, 1 + rate dt], keeps a barrier "actively enforced" for ``release_s``
    after it last engaged, and limits the applied aggregate's change per step the same way, so
    that noise and barriers engaging or releasing cannot make psi jump up (docs/method.md).
    """

    def __init__(
        self, config: TrustConfig, team_size: int, dt: float = 0.01, mass: float = 1.0
    ) -> None:
        self.config = config
        others = max(1.0, team_size - 1.0)
        self.expected = others
        """The teammates the agent expects, n - 1 (at least 1): what a team quantity (the
        assist, the backup's brake) is split over."""
        self.psi_max = max(config.psi_max if config.psi_max is not None else others, config.psi_min)
        if config.initial is not None:
            init = config.initial
        else:
            init = others if config.start == "team" else 1.0
        self.initial = min(max(init, config.psi_min), self.psi_max)
        self._sign = -1.0 if config.sign == "decreasing" else 1.0
        self.smoothed = config.update == "smoothed"
        self.dt = float(dt)
        self._beta = self.dt / (config.error_filter_s + self.dt)
        self._rise = config.rate_per_s * self.dt
        self._fall = min(config.fall_rate_per_s * self.dt, 0.99)
        self._release = round(config.release_s / self.dt)
        self._error_scale = tuple(sorted(config.error_scale.items()))
        self._per_accel = config.error_units == "acceleration"
        self.mass = float(mass)
        """The load's mass [kg] (``error_units: acceleration``)."""
        self.reset()

    def reset(self) -> None:
        self._keys: tuple[str, ...] = ()
        self._index: dict[str, int] = {}
        self._psi = np.zeros(0)
        self._err = np.zeros(0)
        self._idle = np.zeros(0, dtype=int)
        self._predicted: np.ndarray | None = None
        self._predicted_scale: np.ndarray | None = None
        self._predicted_keys: tuple[str, ...] = ()
        self._predicted_index: dict[str, int] = {}
        self._applied: float | None = None

    @property
    def psi(self) -> dict[str, float]:
        """psi(h)[k+1] of every barrier present at the last step, by key."""
        return dict(zip(self._keys, self._psi.tolist(), strict=True))

    def set_trust(self, key: str, psi: float) -> None:
        """Set barrier ``key``'s trust psi(h) (clamped) as if the last step had left it there;
        a key the last step did not have is added."""
        if key not in self._index:
            self._index = {**self._index, key: len(self._keys)}
            self._keys = (*self._keys, key)
            self._psi = np.append(self._psi, 0.0)
            self._err = np.append(self._err, 0.0)
            self._idle = np.append(self._idle, self._release + 1)
        self._psi = self._psi.copy()
        self._psi[self._index[key]] = self._clamp(psi)

    def tau(self, error: float, kind: str) -> float:
        """tau(e): bounded by tau_max, zero at zero, sign per ``config.sign``."""
        scale = self.config.error_scale[kind]
        return self._sign * self.config.tau_max * math.tanh(error / scale)

    def _clamp(self, psi: float) -> float:
        return min(max(psi, self.config.psi_min), self.psi_max)

    def aggregate(
        self, barriers: BarrierSet | Sequence[Barrier], engaged: Sequence[bool] | np.ndarray
    ) -> tuple[float, dict[str, float]]:
        """psi[k] (45) and each barrier's psi(h)[k]; then psi(h)[k+1] by (48) for the actively
        enforced barriers, from their prediction errors."""
        bs = as_barrier_set(barriers)
        agg, used = self.aggregate_rows(bs, engaged)
        return agg, dict(zip(bs.keys, used.tolist(), strict=True))

    def aggregate_rows(
        self, bs: BarrierSet, engaged: Sequence[bool] | np.ndarray
    ) -> tuple[float, np.ndarray]:
        """:meth:`aggregate` with psi(h)[k] as an array in the rows' order."""
        if not self.config.enabled:
            return 1.0, np.ones(len(bs))
        cfg = self.config
        same = bs.keys is self._keys
        idx = _identity(len(bs)) if same else _positions(self._index, bs.keys)
        has_pred = self._predicted is not None
        if not has_pred or self._predicted_keys is self._keys:
            pidx = idx
        elif bs.keys is self._predicted_keys:
            pidx = _identity(len(bs))
        else:
            pidx = _positions(self._predicted_index, bs.keys)
        if self._per_accel and has_pred:
            # the expected size of each row's error, from the rows of the prediction's step
            scale = self._predicted_scale[pidx] if len(pidx) else np.zeros(0)
        else:
            scale = _scales(bs.kinds, self._error_scale)
        psi, err, idle, used, mean = _trust_rows(
            idx,
            pidx,
            self._psi,
            self._err,
            self._idle,
            self._predicted if has_pred else self._psi,
            bs.h,
            scale,
            np.asarray(engaged, dtype=np.bool_),
            self.initial,
            self._release,
            self.smoothed,
            has_pred,
            self._beta,
            self._sign * cfg.tau_max,
            self._fall,
            self._rise,
            cfg.psi_min,
            self.psi_max,
        )
        if bs.keys != self._keys:
            self._keys, self._index = bs.keys, {k: i for i, k in enumerate(bs.keys)}
        self._psi, self._err, self._idle = psi, err, idle
        agg = self._clamp(mean) if len(bs) else self._clamp(self.initial)
        if self.smoothed and self._applied is not None:
            lo, hi = self._applied * (1.0 - self._fall), self._applied * (1.0 + self._rise)
            agg = min(max(agg, lo), hi)
        self._applied = agg
        return agg, used

    def predict(
        self, barriers: BarrierSet | Iterable[Barrier], u_applied: np.ndarray, dt: float
    ) -> None:
        """Store h_hat[k+1] by (46)/(47) from this step's barriers and applied input."""
        if self.config.enabled:
            bs = barriers if isinstance(barriers, BarrierSet) else as_barrier_set(list(barriers))
            self._predicted = bs.predicted_next(u_applied, dt)
            if self._per_accel:
                self._predicted_scale = _expected_errors(
                    bs.degree, bs.lg, self.mass * self.config.error_accel_mps2, dt
                )
            if bs.keys == self._keys:
                self._predicted_keys, self._predicted_index = self._keys, self._index
            else:
                self._predicted_keys = bs.keys
                self._predicted_index = {k: i for i, k in enumerate(bs.keys)}


@numba.njit(cache=True)
def _expected_errors(degree, lg, input_n, dt):
    """Each row's one-step prediction error from an unexpected input of ``input_n`` newtons
    along its most sensitive direction: |L_g h| input_n dt (relative degree 1, (46)) or
    |L_g h| input_n dt^2 / 2 (degree 2, (47)); at least 1e-12 (a row that no input moves)."""
    out = np.empty(degree.size)
    for i in range(degree.size):
        g = 0.0
        for j in range(lg.shape[1]):
            g += lg[i, j] * lg[i, j]
        step = dt if degree[i] == 1 else 0.5 * dt * dt
        out[i] = max(np.sqrt(g) * input_n * step, 1e-12)
    return out


def _positions(index: dict[str, int], keys: tuple[str, ...]) -> np.ndarray:
    """Each key's row in the last step (-1: new), read-only as :func:`_identity`'s rows are
    (one compiled signature of ``_trust_rows``)."""
    out = np.fromiter((index.get(k, -1) for k in keys), dtype=np.int64, count=len(keys))
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=256)
def _identity(n: int) -> np.ndarray:
    """0..n-1 (read-only): every key in the same row as last step."""
    out = np.arange(n, dtype=np.int64)
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=256)
def _scales(kinds: tuple[str, ...], error_scale: tuple[tuple[str, float], ...]) -> np.ndarray:
    """Each row's error scale of tau (cached by layout: a step's layout repeats)."""
    by_kind = dict(error_scale)
    out = np.array([by_kind[k] for k in kinds], dtype=float)
    out.flags.writeable = False
    return out


@numba.njit(cache=True)
def _trust_rows(
    idx,
    pidx,
    psi_prev,
    err_prev,
    idle_prev,
    predicted,
    h,
    scale,
    engaged,
    initial,
    release,
    smoothed,
    has_pred,
    beta,
    tau_max,
    fall,
    rise,
    psi_min,
    psi_max,
):
    """(45)/(48) over the rows (``TrustBank``): psi(h)[k+1], filtered errors, idle counts,
    psi(h)[k], and the mean of psi(h)[k] over the actively enforced rows (all rows if none)."""
    n = idx.size
    psi, err, used = np.empty(n), np.empty(n), np.empty(n)
    idle = np.empty(n, dtype=np.int64)
    total, count, total_all = 0.0, 0, 0.0
    for i in range(n):
        j = idx[i]
        u = psi_prev[j] if j >= 0 else initial
        e_prev = err_prev[j] if j >= 0 else 0.0
        if smoothed:
            idle[i] = 0 if engaged[i] else (idle_prev[j] if j >= 0 else release + 1) + 1
            active = idle[i] <= release
        else:
            idle[i] = 0
            active = engaged[i]
        p, e_new = u, e_prev
        if has_pred and active and pidx[i] >= 0:
            error = predicted[pidx[i]] - h[i]
            if smoothed:
                e_new = e_prev + beta * (error - e_prev)
                factor = 1.0 + min(max(tau_max * np.tanh(e_new / scale[i]), -fall), rise)
            else:
                factor = 1.0 + tau_max * np.tanh(error / scale[i])
            p = min(max(factor * u, psi_min), psi_max)
        psi[i], err[i], used[i] = p, e_new, u
        total_all += u
        if active:
            total += u
            count += 1
    mean = total / count if count else (total_all / n if n else 0.0)
    return psi, err, idle, used, mean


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
