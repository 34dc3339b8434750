"""Dynamic trust, section IV-E, eqs. (45)-(49)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cotransport_agent.barrier import Barrier
from cotransport_agent.config import TrustConfig
from cotransport_agent.trust import TrustBank, apply_trust

DT = 0.01
U = np.zeros(4)


def paper_trust(**kw) -> TrustConfig:
    """(45)/(48) as written, with the original psi_max (the defaults smooth it: see below)."""
    return TrustConfig(**({"update": "paper", "psi_max": 10.0, "start": "team"} | kw))


def fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def barrier(key: str, h: float, kind: str | None = None, degree: int | None = None) -> Barrier:
    """A barrier with no drift: its prediction (46)/(47) one step ahead is h itself."""
    kind = kind or ("d" if key.startswith("d") else key)
    degree = degree or (2 if kind == "d" else 1)
    return Barrier(key, kind, degree, h, 0.0, np.zeros(4), 0.0)


def step(bank: TrustBank, bars: list[Barrier], engaged: list[bool]):
    psi, used = bank.aggregate(bars, engaged)
    bank.predict(bars, U, DT)
    return psi, used


# -- tau ---------------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    e1=fl(-10.0, 10.0),
    e2=fl(-10.0, 10.0),
    tau_max=fl(0.01, 0.99),
    scale=fl(1e-3, 1.0),
    kind=st.sampled_from(["d", "v", "omega"]),
)
def test_tau_bounded_signed_monotone(e1, e2, tau_max, scale, kind):
    scales = {"d": 0.5, "v": 0.5, "omega": 0.5} | {kind: scale}
    dec = TrustBank(paper_trust(tau_max=tau_max, error_scale=scales), 4)
    inc = TrustBank(paper_trust(tau_max=tau_max, error_scale=scales, sign="paper_nondecreasing"), 4)
    for e in (e1, e2):
        t = dec.tau(e, kind)
        assert abs(t) <= tau_max
        assert 1.0 + t > 0.0  # every update factor keeps psi positive
        if e > 0:
            assert t < 0 or (t == 0 and e / scale < 1e-300)
        elif e < 0:
            assert t > 0 or (t == 0 and -e / scale < 1e-300)
        assert inc.tau(e, kind) == pytest.approx(-t, abs=1e-15)
    lo, hi = sorted((e1, e2))
    assert dec.tau(lo, kind) >= dec.tau(hi, kind)  # non-increasing
    assert inc.tau(lo, kind) <= inc.tau(hi, kind)  # non-decreasing
    assert dec.tau(0.0, kind) == 0.0 and inc.tau(0.0, kind) == 0.0


def test_tau_saturates_at_tau_max():
    bank = TrustBank(paper_trust(tau_max=0.3), 3)
    assert bank.tau(1e3, "d") == pytest.approx(-0.3)
    assert bank.tau(-1e3, "v") == pytest.approx(0.3)
    # the error scale sets the slope: tau(scale) = -tau_max tanh(1)
    assert bank.tau(0.01, "omega") == pytest.approx(-0.3 * math.tanh(1.0))


# -- initial value -----------------------------------------------------------------------------
@pytest.mark.parametrize(("n", "expected"), [(1, 1.0), (2, 1.0), (3, 2.0), (4, 3.0), (8, 7.0)])
def test_initial_trust_is_n_minus_1(n, expected):
    bank = TrustBank(paper_trust(), n)
    psi, used = bank.aggregate([barrier("v", 1.0)], [False])
    assert psi == expected
    assert used == {"v": expected}


@pytest.mark.parametrize("n", [1, 4, 16])
def test_trust_starts_alone_by_default(n):
    """``start: alone`` (the default): a new barrier's trust is 1 whatever the team, the agent
    first corrects as if alone; an explicit ``initial`` still wins."""
    bank = TrustBank(TrustConfig(), n)
    assert bank.aggregate([barrier("d/0/0", 1.0)], [True])[0] == 1.0
    assert bank.expected == max(1.0, n - 1.0)  # what the assist and the brake are split over
    assert TrustBank(TrustConfig(initial=2.0), n).aggregate([barrier("v", 1.0)], [True])[0] == (
        min(2.0, max(1.0, n - 1.0))
    )


def test_initial_trust_explicit_and_clamped():
    assert TrustBank(paper_trust(initial=2.5), 10).aggregate([barrier("v", 1.0)], [True])[0] == 2.5
    # n - 1 = 19 beyond psi_max = 10
    assert TrustBank(paper_trust(), 20).aggregate([barrier("v", 1.0)], [True])[0] == 10.0
    assert TrustBank(paper_trust(initial=0.2), 4).aggregate([barrier("v", 1.0)], [True])[0] == 1.0


# -- update rule (48) ---------------------------------------------------------------------------
@pytest.mark.parametrize("sign", ["decreasing", "paper_nondecreasing"])
def test_less_safe_than_predicted_lowers_trust(sign):
    bank = TrustBank(paper_trust(sign=sign, tau_max=0.2, initial=3.0), 4)
    step(bank, [barrier("d/0/0", 1.0)], [True])  # predicts h = 1.0 for the next step
    psi, used = step(bank, [barrier("d/0/0", 0.9)], [True])  # worse: error = +0.1
    assert used["d/0/0"] == 3.0  # psi(h)[k] is used this step; (48) gives psi(h)[k+1]
    psi, used = step(bank, [barrier("d/0/0", 0.9)], [True])
    factor = 1.0 - 0.2 * math.tanh(0.1 / 0.01)
    if sign == "decreasing":
        assert used["d/0/0"] == pytest.approx(3.0 * factor)
        assert used["d/0/0"] < 3.0
    else:
        assert used["d/0/0"] > 3.0
    assert psi == used["d/0/0"]


@pytest.mark.parametrize("kind", ["d", "v", "omega"])
def test_safer_than_predicted_raises_trust(kind):
    key = "d/4/2" if kind == "d" else kind
    bank = TrustBank(paper_trust(initial=2.0), 4)
    step(bank, [barrier(key, 0.5, kind)], [True])
    step(bank, [barrier(key, 0.52, kind)], [True])  # better than predicted: error = -0.02
    _, used = step(bank, [barrier(key, 0.52, kind)], [True])
    assert used[key] == pytest.approx(2.0 * (1.0 + 0.2 * math.tanh(2.0)))


def test_prediction_uses_the_applied_input_and_barrier_model():
    """h_hat by (47) with the barrier's own derivatives: a barrier that evolves exactly as it
    predicted keeps its trust."""
    bank = TrustBank(paper_trust(initial=3.0), 4)
    u = np.array([1.0, 0.0, 0.0, 0.0])
    b0 = Barrier("d/0/0", "d", 2, 1.0, -2.0, np.array([4.0, 0.0, 0.0, 0.0]), 1.0)
    bank.aggregate([b0], [True])
    bank.predict([b0], u, DT)
    h1 = 1.0 + DT * -2.0 + 0.5 * DT * DT * (1.0 + 4.0)
    bank.aggregate([barrier("d/0/0", h1)], [True])
    bank.predict([barrier("d/0/0", h1)], u, DT)
    assert bank.aggregate([barrier("d/0/0", h1)], [True])[1]["d/0/0"] == pytest.approx(3.0)


def test_unengaged_barriers_keep_their_trust():
    bank = TrustBank(paper_trust(initial=3.0), 4)
    bars = [barrier("v", 1.0), barrier("d/0/0", 1.0)]
    step(bank, bars, [False, True])
    worse = [barrier("v", 0.5), barrier("d/0/0", 0.5)]
    step(bank, worse, [False, True])
    psi, used = step(bank, worse, [False, True])
    assert used["v"] == 3.0
    assert used["d/0/0"] < 3.0
    # (45): the aggregate is the mean over the engaged barriers only
    assert psi == pytest.approx(used["d/0/0"])


def test_aggregate_is_the_mean_of_engaged_barriers():
    bank = TrustBank(paper_trust(initial=3.0), 4)
    keys = ["d/0/0", "d/1/0", "v"]
    step(bank, [barrier(k, 1.0) for k in keys], [True, True, False])
    step(bank, [barrier("d/0/0", 0.0), barrier("d/1/0", 2.0), barrier("v", 1.0)], [True] * 3)
    psi, used = bank.aggregate([barrier(k, 1.0) for k in keys], [True, True, False])
    assert used["d/0/0"] < 3.0 < used["d/1/0"]
    assert psi == pytest.approx(0.5 * (used["d/0/0"] + used["d/1/0"]))
    # nothing engaged: the mean over every present barrier
    psi, used = bank.aggregate([barrier(k, 1.0) for k in keys], [False] * 3)
    assert psi == pytest.approx(np.mean(list(used.values())))


def test_disappearing_barrier_restarts_from_initial():
    bank = TrustBank(paper_trust(initial=3.0), 4)
    step(bank, [barrier("v", 1.0), barrier("d/7/0", 1.0)], [False, True])
    for _ in range(3):
        step(bank, [barrier("v", 1.0), barrier("d/7/0", 0.5)], [False, True])
    _, used = step(bank, [barrier("v", 1.0), barrier("d/7/0", 0.5)], [False, True])
    assert used["d/7/0"] < 3.0
    step(bank, [barrier("v", 1.0)], [False])  # the obstacle left view
    _, used = step(bank, [barrier("v", 1.0), barrier("d/7/0", 0.5)], [False, True])
    assert used["d/7/0"] == 3.0  # instantiated again: initial trust, no stale prediction
    _, used = step(bank, [barrier("v", 1.0), barrier("d/7/0", 0.5)], [False, True])
    assert used["d/7/0"] == 3.0


@settings(max_examples=40, deadline=None)
@given(
    data=st.lists(
        st.tuples(
            st.lists(
                st.tuples(
                    st.sampled_from(["v", "omega", "d/0/0", "d/1/3"]), fl(-5, 5), st.booleans()
                ),
                max_size=4,
            ),
            fl(-1.0, 1.0),
        ),
        min_size=1,
        max_size=30,
    ),
    psi_min=fl(0.5, 2.0),
    width=fl(0.0, 8.0),
    sign=st.sampled_from(["decreasing", "paper_nondecreasing"]),
)
def test_psi_stays_within_bounds(data, psi_min, width, sign):
    cfg = paper_trust(psi_min=psi_min, psi_max=psi_min + width, tau_max=0.9, sign=sign)
    bank = TrustBank(cfg, 5)
    for items, u0 in data:
        seen: dict[str, tuple[float, bool]] = {}
        for key, h, on in items:
            seen[key] = (h, on)
        bars = [barrier(k, h) for k, (h, _) in seen.items()]
        engaged = [on for _, on in seen.values()]
        psi, used = bank.aggregate(bars, engaged)
        assert cfg.psi_min <= psi <= cfg.psi_max
        assert set(used) == set(seen)
        for v in used.values():
            assert cfg.psi_min <= v <= cfg.psi_max
        bank.predict(bars, np.full(4, u0), DT)


def test_disabled_trust_is_one():
    bank = TrustBank(paper_trust(enabled=False), 4)
    bars = [barrier("v", 1.0), barrier("d/0/0", 1.0)]
    for h in (1.0, 0.1, 0.0):
        psi, used = step(bank, [barrier("v", h), barrier("d/0/0", h)], [True, True])
        assert psi == 1.0
        assert used == {"v": 1.0, "d/0/0": 1.0}
    assert bank.aggregate(bars, [False, False])[0] == 1.0


def test_reset_forgets_everything():
    bank = TrustBank(paper_trust(initial=3.0), 4)
    step(bank, [barrier("v", 1.0)], [True])
    step(bank, [barrier("v", 0.0)], [True])
    bank.reset()
    _, used = step(bank, [barrier("v", 0.0)], [True])
    assert used["v"] == 3.0
    _, used = step(bank, [barrier("v", 0.0)], [True])
    assert used["v"] == 3.0


# -- apply_trust (49) -------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(
    u_bar=st.tuples(*[fl(-50, 50)] * 4),
    u_nom=st.tuples(*[fl(-50, 50)] * 4),
    psi=fl(0.5, 10.0),
)
def test_apply_trust_modes(u_bar, u_nom, psi):
    u_bar, u_nom = np.array(u_bar), np.array(u_nom)
    np.testing.assert_allclose(apply_trust(u_bar, u_nom, psi, "input"), u_bar / psi, rtol=1e-14)
    corr = apply_trust(u_bar, u_nom, psi, "correction")
    np.testing.assert_allclose(corr, u_nom + (u_bar - u_nom) / psi, rtol=1e-12, atol=1e-12)
    # correction mode leaves a feasible nominal (u_bar == u_nom) untouched
    np.testing.assert_allclose(apply_trust(u_nom, u_nom, psi, "correction"), u_nom, atol=1e-12)
    # psi = 1 is the untrusting agent: it applies the QP's answer as is
    np.testing.assert_allclose(apply_trust(u_bar, u_nom, 1.0, "input"), u_bar)
    np.testing.assert_allclose(apply_trust(u_bar, u_nom, 1.0, "correction"), u_bar, atol=1e-12)


# -- the smoothed update (beyond the paper) ------------------------------------------------------
def smoothed(**kw) -> TrustConfig:
    return TrustConfig(**({"initial": 3.0, "psi_max": 10.0} | kw))


@pytest.mark.parametrize(("h1", "factor"), [(0.0, 1.0 - 0.05), (2.0, 1.0 + 0.02)])
def test_smoothed_step_is_rate_limited(h1, factor):
    """Each step's factor is within [1 - fall_rate dt, 1 + rate dt], however large the error."""
    cfg = smoothed(rate_per_s=2.0, fall_rate_per_s=5.0, error_filter_s=0.0, tau_max=0.9)
    bank = TrustBank(cfg, 4, dt=0.01)
    step(bank, [barrier("d/0/0", 1.0)], [True])
    step(bank, [barrier("d/0/0", h1)], [True])
    _, used = step(bank, [barrier("d/0/0", h1)], [True])
    assert used["d/0/0"] == pytest.approx(3.0 * factor)


def test_smoothed_error_is_low_passed():
    """A one-step error moves psi by the filtered error only: beta = dt / (T + dt)."""
    cfg = smoothed(error_filter_s=0.09, rate_per_s=1e3, tau_max=0.2)
    bank = TrustBank(cfg, 4, dt=0.01)
    step(bank, [barrier("d/0/0", 1.0)], [True])
    step(bank, [barrier("d/0/0", 0.999)], [True])  # error +0.001 once
    _, used = step(bank, [barrier("d/0/0", 0.999)], [True])
    e = 0.1 * 0.001
    assert used["d/0/0"] == pytest.approx(3.0 * (1.0 - 0.2 * math.tanh(e / 0.01)))


def test_smoothed_hysteresis_keeps_enforcing_for_release_s():
    """A barrier that stops engaging still counts as enforced (its trust updates and it alone
    sets the aggregate) for release_s, then no longer."""
    bank = TrustBank(smoothed(release_s=0.03, rate_per_s=1e3, error_filter_s=0.0), 4, dt=0.01)
    step(bank, [barrier("v", 1.0), barrier("d/0/0", 1.0)], [False, True])
    trace = []
    for k in range(1, 8):  # h falls 0.1 a step: an error of +0.1 at every step
        _, used = step(bank, [barrier("v", 1.0), barrier("d/0/0", 1.0 - 0.1 * k)], [False] * 2)
        trace.append(used["d/0/0"])
    # psi(h)[k] is used at step k; updates happen at the 3 released steps within release_s
    assert trace[0] == 3.0
    assert trace[0] > trace[1] > trace[2] > trace[3]
    assert trace[3] == trace[4] == trace[5] == trace[6]


def test_smoothed_aggregate_cannot_jump():
    """Engaging a barrier of low trust moves the applied aggregate by at most fall_rate dt,
    and releasing it lets the aggregate rise by at most rate dt."""
    bank = TrustBank(smoothed(rate_per_s=2.0, fall_rate_per_s=10.0, release_s=0.0), 4, dt=0.01)
    psi0, _ = step(bank, [barrier("v", 1.0)], [False])
    assert psi0 == 3.0
    bank.set_trust("d/0/0", 1.0)
    psi1, _ = step(bank, [barrier("v", 1.0), barrier("d/0/0", 1.0)], [False, True])
    assert psi1 == pytest.approx(3.0 * (1 - 0.1))
    psi2, _ = step(bank, [barrier("v", 1.0)], [False])  # the obstacle left view
    assert psi2 == pytest.approx(psi1 * (1 + 0.02))


@pytest.mark.parametrize(("n", "expected"), [(2, 1.0), (4, 3.0), (16, 15.0)])
def test_default_psi_max_is_n_minus_1(n, expected):
    bank = TrustBank(TrustConfig(initial=100.0), n)
    assert bank.aggregate([barrier("v", 1.0)], [False])[0] == expected


# -- the increment reading of (49) ----------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(
    u_bar=st.tuples(*[fl(-50, 50)] * 4),
    u_nom=st.tuples(*[fl(-50, 50)] * 4),
    psi=fl(1.0, 10.0),
)
def test_increment_converges_to_the_qp_solution(u_bar, u_nom, psi):
    """With u_bar and u_nom held, u_k -> u_bar geometrically with ratio 1 - 1/psi."""
    u_bar, u_nom = np.array(u_bar), np.array(u_nom)
    c = np.zeros(4)
    for k in range(1, 6):
        u = apply_trust(u_bar, u_nom, psi, "increment", c)
        c = u - u_nom
        expected = u_bar + (1.0 - 1.0 / psi) ** k * (u_nom - u_bar)
        np.testing.assert_allclose(u, expected, atol=1e-9 * (1 + np.abs(u_bar).max()))


def test_increment_shares_a_correction_in_one_step():
    """N identical followers with psi = N that each need the team to add C: each QP asks for
    the whole C (zeroth-order prediction), each takes C / N, the team adds exactly C."""
    n, target = 3, np.array([6.0, 0.0, 0.0, 0.0])
    u = [apply_trust(target, np.zeros(4), float(n), "increment", np.zeros(4)) for _ in range(n)]
    np.testing.assert_allclose(sum(u), target)


# -- the prediction error in acceleration units (error_units: acceleration) -------------------
def test_expected_errors_hand_worked():
    from cotransport_agent.trust import _expected_errors

    lg = np.array([[3.0, 4.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 6.0, 8.0]])
    out = _expected_errors(np.array([1, 2, 2]), lg, 20.0, 0.01)
    # |L_g h| = 5 and 10; 20 N; dt = 0.01: 5 * 20 * dt, 1e-12 (no input moves it), 10 * 20 dt^2/2
    np.testing.assert_allclose(out, [1.0, 1e-12, 0.01], rtol=1e-12)


def _tau_after_surprise(units: str, hz: float, accel: float, degree: int) -> float:
    """The trust factor after one step in which the load had ``accel`` m/s^2 more along the
    row's most sensitive direction than predicted (an unexpected input m accel on a row with
    L_g h = [2/m, 0, 0, 0]), mass 20 kg."""
    dt, mass = 1.0 / hz, 20.0
    cfg = paper_trust(initial=3.0, error_units=units, error_accel_mps2=0.5)
    bank = TrustBank(cfg, 4, dt, mass)
    lg = np.array([2.0 / mass, 0.0, 0.0, 0.0])
    key, kind = ("d/0/0", "d") if degree == 2 else ("v", "v")
    b0 = Barrier(key, kind, degree, 1.0, 0.0, lg, 0.0)
    bank.aggregate([b0], [True])
    bank.predict([b0], U, dt)
    effect = float(lg @ np.array([mass * accel, 0.0, 0.0, 0.0]))  # on h_dot or h_ddot
    step_ = dt if degree == 1 else 0.5 * dt * dt
    worse = Barrier(key, kind, degree, 1.0 - effect * step_, 0.0, lg, 0.0)
    bank.aggregate([worse], [True])
    bank.predict([worse], U, dt)
    return bank.aggregate([worse], [True])[1][key] / 3.0


@pytest.mark.parametrize("degree", [1, 2])
def test_an_unexpected_acceleration_moves_trust_alike_at_every_rate(degree):
    """``error_units: acceleration``: the error is measured against its expected size, so the
    same unexpected acceleration of the load gives the same factor (1 - tau_max tanh(a / a_s))
    at 20 and at 100 Hz; ``barrier`` units do not (a step's error grows with dt^r)."""
    for accel in (0.1, 0.5, 2.0):
        expected = 1.0 - 0.2 * math.tanh(accel / 0.5)
        for hz in (20.0, 100.0):
            assert _tau_after_surprise("acceleration", hz, accel, degree) == pytest.approx(
                expected, rel=1e-9
            )
    slow = _tau_after_surprise("barrier", 20.0, 0.1, degree)
    fast = _tau_after_surprise("barrier", 100.0, 0.1, degree)
    assert slow < fast < 1.0
