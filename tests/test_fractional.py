"""Fractional operators against closed forms: convergence orders, fast vs full memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.fractional import METHODS, FractionalOperator, gl_weights, make_operator

G = math.gamma
STEPS = (1e-2, 1e-3, 1e-4)


def run(order: float, method: str, h: float, T: float, f) -> np.ndarray:
    op = FractionalOperator(order, h, method=method)
    n = round(T / h)
    return np.array([op.update(f(k * h)) for k in range(n + 1)])


def mittag_leffler(a: float, b: float, z: float) -> float:
    """E_{a,b}(z) = sum_k z^k / Gamma(a k + b) by its series, terms formed in logs (|z| <= ~100)."""
    if z == 0.0:
        return 1.0 / G(b)
    lz, sign = math.log(abs(z)), (-1.0 if z < 0.0 else 1.0)
    total, biggest = 0.0, 0.0
    for k in range(2000):
        term = sign**k * math.exp(k * lz - math.lgamma(a * k + b))
        total += term
        biggest = max(biggest, abs(term))
        if k > 5 and abs(term) < 1e-18 * biggest:
            return total
    raise ArithmeticError(f"Mittag-Leffler series did not converge for z={z}")


def observed_orders(errors: list[float]) -> list[float]:
    return [math.log10(errors[i] / errors[i + 1]) for i in range(len(errors) - 1)]


@pytest.mark.parametrize(("method", "expected"), [("gl", 1.0), ("l1", 1.5)])
def test_derivative_of_t_squared_converges_at_the_scheme_order(method, expected):
    # D^0.5 t^2 = Gamma(3)/Gamma(2.5) t^1.5, at t = 1
    exact = G(3) / G(2.5)
    errors = [abs(run(0.5, method, h, 1.0, lambda t: t * t)[-1] - exact) for h in STEPS]
    orders = observed_orders(errors)
    assert all(abs(p - expected) < 0.05 for p in orders), (errors, orders)
    assert errors[-1] < (1e-4 if method == "gl" else 1e-6)


@pytest.mark.parametrize(("method", "expected"), [("gl", 1.0), ("l1", 2.0)])
def test_integral_of_t_squared_converges_at_the_scheme_order(method, expected):
    # I^0.5 t^2 = Gamma(3)/Gamma(3.5) t^2.5, at t = 1 (l1 for integrals: product trapezoid)
    exact = G(3) / G(3.5)
    errors = [abs(run(-0.5, method, h, 1.0, lambda t: t * t)[-1] - exact) for h in STEPS]
    orders = observed_orders(errors)
    assert all(abs(p - expected) < 0.05 for p in orders), (errors, orders)


def test_mittag_leffler_series_matches_the_integral_form():
    # RL = Caputo for sin (sin 0 = 0): D^0.5 sin t = 1/Gamma(0.5) int_0^t cos(s) (t-s)^-0.5 ds
    from scipy.integrate import quad

    for t in (0.3, 2.0, 7.5):
        integral, _ = quad(math.cos, 0.0, t, weight="alg", wvar=(0.0, -0.5))
        assert t**0.5 * mittag_leffler(2.0, 1.5, -t * t) == pytest.approx(integral / G(0.5), rel=1e-9)


@pytest.mark.parametrize(("method", "expected"), [("gl", 1.0), ("l1", 1.5)])
def test_derivative_of_sine_is_the_mittag_leffler_form_not_the_weyl_shift(method, expected):
    T = 1.5
    exact = T**0.5 * mittag_leffler(2.0, 1.5, -T * T)
    errors = [abs(run(0.5, method, h, T, math.sin)[-1] - exact) for h in STEPS[:2]]
    assert abs(observed_orders(errors)[0] - expected) < 0.1, errors
    # the Weyl answer sin(t + pi/4) is a different function: the operator must not produce it
    assert abs(math.sin(T + math.pi / 4) - exact) > 0.05
    assert errors[-1] < 0.2 * abs(math.sin(T + math.pi / 4) - exact)


@pytest.mark.parametrize("order", [0.5, -0.5, 0.3, -0.7, 0.9, -0.1])
def test_soe_agrees_with_full_memory_over_200_s(order):
    h, n = 0.01, 20001
    f = [1.0 + 0.3 * math.sin(k * h) + 0.2 * math.cos(3.1 * k * h) for k in range(n)]
    fast = FractionalOperator(order, h, method="soe")
    full = FractionalOperator(order, h, method="gl")
    y_fast = np.array([fast.update(v) for v in f])
    y_full = np.array([full.update(v) for v in f])
    rel = np.max(np.abs(y_fast - y_full)) / np.max(np.abs(y_full))
    assert rel < 1e-6, rel
    assert fast.state_size == fast.soe_terms + 8  # O(1) memory, whatever the history length
    assert full.state_size >= n


def test_integral_memory_is_not_truncated():
    # I^0.5 (1 + 0.3 sin t) at t = 200 s is ~ 2 sqrt(t/pi) = 15.96 + O(1) from the sine:
    # a 10 s window would give ~ 4 (a short memory is wrong). The constant part is checked exactly.
    h, n = 0.01, 20001
    for method in METHODS:
        op = FractionalOperator(-0.5, h, method=method)
        for _ in range(n):
            y = op.update(1.0)
        assert y == pytest.approx(2.0 * math.sqrt(200.0 / math.pi), rel=2e-4), method


def test_integer_orders_are_exact():
    h = 0.1
    ident = make_operator(0.0, h)
    diff = make_operator(1.0, h)
    cum = make_operator(-1.0, h)
    trap = make_operator(-1.0, h, "l1")
    vals = [0.0, 1.0, 4.0, 9.0]
    outs = [(ident.update(v), diff.update(v), cum.update(v), trap.update(v)) for v in vals]
    assert [o[0] for o in outs] == vals
    assert [o[1] for o in outs] == pytest.approx([0.0, 10.0, 30.0, 50.0])
    assert outs[-1][2] == pytest.approx(h * 14.0)
    assert outs[-1][3] == pytest.approx(h * (1.0 + 4.0 + 4.5))


def test_history_grows_past_capacity_without_changing_results():
    h = 0.01
    small = FractionalOperator(0.5, h, capacity=7)
    big = FractionalOperator(0.5, h, capacity=1000)
    f = [math.sin(0.1 * k) for k in range(300)]
    assert [small.update(v) for v in f] == [big.update(v) for v in f]
    assert small.state_size >= 300


def test_gl_weights_continue_bit_for_bit():
    full = gl_weights(-0.3, 50)
    head = gl_weights(-0.3, 20)
    tail = gl_weights(-0.3, 50, start=(20, float(head[-1])))
    assert np.array_equal(np.concatenate([head, tail]), full)


@pytest.mark.parametrize("method", METHODS)
def test_reset_replays_bit_for_bit(method):
    op = FractionalOperator(-0.4, 0.01, method=method)
    f = [math.cos(0.05 * k) for k in range(200)]
    first = [op.update(v) for v in f]
    op.reset()
    assert [op.update(v) for v in f] == first


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"order": 1.5, "h": 0.01}, ["order=1.5", "[-1, 1]"]),
        ({"order": 0.5, "h": 0.0}, ["h=0.0"]),
        ({"order": 0.5, "h": 0.01, "method": "fft"}, ["method='fft'", "'gl'", "'soe'"]),
    ],
)
def test_bad_arguments_name_the_value(kwargs, words):
    with pytest.raises(ValueError) as info:
        FractionalOperator(**kwargs)
    for word in words:
        assert word in str(info.value)
