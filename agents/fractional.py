"""Stepwise Riemann-Liouville fractional operators of a sampled scalar signal.

``FractionalOperator(order, h).update(f_k)`` pushes the sample f(t_k), t_k = k*h from t_0 = 0 (the
lower limit of the operator is 0), and returns (D^order f)(t_k). ``order`` in (0, 1) is a derivative,
in (-1, 0) an integral (D^-g = I^g, the Riemann-Liouville integral); the integer orders -1, 0 and 1
are exact cheap special cases (running sum, identity, backward difference).

Methods (the same ``update`` for all):

``"gl"``  Grunwald-Letnikov with full memory: D^a f(t_n) ~ h^-a sum_{j=0..n} w_j f_{n-j},
          w_0 = 1, w_j = w_{j-1} (1 - (a+1)/j). First order in h. The history is preallocated
          (``capacity`` samples, growing by doubling, stored newest first so that the sum is one
          contiguous dot product per step).
``"l1"``  For derivatives, the L1 scheme (derivative of the piecewise-linear interpolant), order
          2 - a for smooth f, converted from Caputo to Riemann-Liouville by adding the exact term
          f_0 t^-a / Gamma(1-a). For integrals, the matching product-trapezoidal rule (integral of the
          piecewise-linear interpolant against the exact kernel), order 2. Full memory.
``"soe"`` Sum of exponentials: the Grunwald-Letnikov discretisation above, with the weights of the
          far history (j >= n0 = 8) replaced by a sum of geometric sequences,
          w_j ~ sum_l c_l x_l^j, from a quadrature of the exact integral representation
          w_j = -sin(pi a)/pi int_0^inf e^{-(j-a) y} (1 - e^{-y})^a dy
          (Gauss-Jacobi near y = 0, composite Gauss-Legendre in ln y beyond). Each geometric sequence
          is one recursively updated state, so the work and memory per step are O(1) (55-70
          states at h = 0.01, 95 at h = 1e-4) and nothing is truncated: the whole history stays in
          the states. The quadrature is chosen at construction so that every weight w_j,
          n0 <= j <= J = horizon/h, has relative error below ``tol`` (or, for J beyond ~1e6, below
          the floating-point floor ~100 J eps of x_l^j); the result then agrees with ``"gl"`` to
          about tol * sum|w_j| / |D^a f| (tested: better than 1e-11 relative over 200 s at
          h = 0.01). Beyond ``horizon`` seconds the far weights slowly lose accuracy (a warning is
          logged once).

``SoeBank`` groups the "soe" operators of one owner (agents/tracking.py: an agent's observer and
controller) so that their far-history states advance in two numpy operations per step instead of two
per operator; the results are bit-identical to standalone operators.

At t_0 = 0 the derivative of a signal with f(0) != 0 is infinite; every method returns a finite
value there: ``gl``/``soe`` their formula h^-a f_0, ``l1`` the singular term at t = h,
f_0 h^-a / Gamma(1-a). The memory of an integral is never truncated (its kernel does not fade).
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)
_multiply, _add = np.multiply, np.add

METHODS: tuple[str, ...] = ("gl", "l1", "soe")
"""Valid values of ``method``."""

_SOE_N0 = 8  # the most recent samples (j < n0) keep their exact Grunwald-Letnikov weights
_DOT_BLOCK = 8192  # OpenBLAS ddot goes multi-threaded above ~10,000 elements: its spinning worker
# threads then steal the CPU from the other processes of a run (measured on 2 cores: mean step 55 us
# against 18 us in blocks), so long histories are summed block by block, single-threaded.


def _dot(w: np.ndarray, f: np.ndarray) -> float:
    """w . f for equal-length 1-D arrays, in blocks of _DOT_BLOCK (deterministic order)."""
    n = f.size
    if n <= _DOT_BLOCK:
        return float(np.dot(w, f))
    s = 0.0
    for i in range(0, n, _DOT_BLOCK):
        s += float(np.dot(w[i : i + _DOT_BLOCK], f[i : i + _DOT_BLOCK]))
    return s


# ----------------------------------------------------------------------------------------- weights
def gl_weights(order: float, n: int, *, start: tuple[int, float] | None = None) -> np.ndarray:
    """Grunwald-Letnikov weights w_j = (-1)^j binom(order, j), j = 0..n-1 (or j = start[0]..n-1
    continuing the recurrence from w_{start[0]-1} = start[1])."""
    j0, w_prev = (1, 1.0) if start is None else start
    j = np.arange(j0, n, dtype=float)
    # one sequential product w_j = w_{j-1} * (1 - (a+1)/j): a continued table is bit-identical
    w = np.cumprod(np.concatenate([[w_prev], 1.0 - (order + 1.0) / j]))
    return w if start is None else w[1:]


def _power_delta(p: float, m: np.ndarray, d: float) -> np.ndarray:
    """(m + d)^p - m^p for m > 0, m + d >= 0, without cancellation: m^p expm1(p log1p(d/m))."""
    with np.errstate(divide="ignore"):  # m + d = 0: log1p(-1) = -inf, expm1(-inf) = -1, exact
        return m**p * np.expm1(p * np.log1p(d / m))


def _power_delta_scalar(p: float, m: float, d: float) -> float:
    """Scalar ``_power_delta``."""
    if m + d == 0.0:
        return -(m**p)
    return m**p * math.expm1(p * math.log1p(d / m))


def _second_difference(p: float, m: np.ndarray) -> np.ndarray:
    """(m+1)^p - 2 m^p + (m-1)^p for m >= 1 (accurate for large m)."""
    m = np.asarray(m, dtype=float)
    return _power_delta(p, m, 1.0) + _power_delta(p, m, -1.0)


def l1_weights(order: float, n: int, j0: int = 0) -> np.ndarray:
    """Convolution weights g_m, m = j0..n-1, of the L1 scheme (order in (0, 1)):
    g_0 = 1, g_m = b_m - b_{m-1}, b_m = (m+1)^(1-a) - m^(1-a)."""
    m = np.arange(max(j0, 1), n, dtype=float)
    tail = _second_difference(1.0 - order, m)
    return np.concatenate([[1.0], tail]) if j0 == 0 else tail


def trapezoid_weights(gamma: float, n: int, j0: int = 0) -> np.ndarray:
    """Convolution weights c_m, m = j0..n-1, of the product-trapezoidal rule for I^gamma:
    c_0 = 1, c_m = (m+1)^(g+1) - 2 m^(g+1) + (m-1)^(g+1)."""
    m = np.arange(max(j0, 1), n, dtype=float)
    tail = _second_difference(gamma + 1.0, m)
    return np.concatenate([[1.0], tail]) if j0 == 0 else tail


# ------------------------------------------------------------------------------ sum of exponentials
def _soe_candidate(order: float, n0: int, J: int, m_gj: int, panel: float, m_gl: int):
    from scipy.special import roots_jacobi, roots_legendre  # heavy; only to build an SOE operator

    a = order
    y0 = 1.0 / J
    xg, wg = roots_jacobi(m_gj, 0.0, a)  # weight (1 + x)^a on [-1, 1]
    y = (xg + 1.0) * y0 / 2.0
    ys = [y]
    ws = [wg * (y0 / 2.0) ** (1.0 + a) * (-np.expm1(-y) / y) ** a]
    y_max = (math.log(1e11) + 5.0) / (n0 - a)
    lo, hi = math.log(y0), math.log(y_max)
    n_panels = max(1, math.ceil((hi - lo) / panel))
    xl, wl = roots_legendre(m_gl)
    edges = np.linspace(lo, hi, n_panels + 1)
    for p in range(n_panels):
        width = edges[p + 1] - edges[p]
        s = (xl + 1.0) / 2.0 * width + edges[p]
        yy = np.exp(s)
        ys.append(yy)
        ws.append(wl * width / 2.0 * yy * (-np.expm1(-yy)) ** a)
    y = np.concatenate(ys)
    w = np.concatenate(ws)
    c = -math.sin(math.pi * a) / math.pi * w * np.exp(a * y)
    return np.exp(-y), c


SOE_CACHE_ENV = "AUV_COSIM_CACHE_DIR"
"""Environment variable: the directory of the on-disk cache of sum-of-exponentials tables (default
``$XDG_CACHE_HOME/auv-cosim`` or ``~/.cache/auv-cosim``; an empty value turns the cache off)."""


def _soe_cache_file(order: float, n0: int, J: int, tol: float) -> Path | None:
    """Where the table of (order, n0, J, tol) is kept on disk, or None when the cache is off.

    The name hashes the arguments with the bytes of this module, so a table built by other code is
    never read back."""
    root = os.environ.get(SOE_CACHE_ENV)
    if root is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = os.path.join(base, "auv-cosim")
    if not root:
        return None
    key = hashlib.sha256(_module_bytes() + repr((float(order), int(n0), int(J), float(tol))).encode())
    return Path(root) / "soe" / f"{key.hexdigest()[:32]}.npy"


@lru_cache(maxsize=1)
def _module_bytes() -> bytes:
    return Path(__file__).read_bytes()


@lru_cache(maxsize=64)
def soe_approximation(order: float, n0: int, J: int, tol: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Nodes x_l, weights c_l with |sum_l c_l x_l^j - w_j| <= tol |w_j| for n0 <= j <= J.

    Returns (x, c, worst relative error seen). Deterministic; cached per (order, n0, J, tol) in
    memory and on disk (:data:`SOE_CACHE_ENV`): the table is the same float64 values either way, and
    a run that reads it back skips scipy's import and the quadrature search (about half a second of
    every process that builds an observer). A cache that cannot be read or written is ignored.
    """
    path = _soe_cache_file(order, n0, J, tol)
    if path is not None:
        try:
            table = np.load(path, allow_pickle=False)
            m = (table.size - 1) // 2
            if table.ndim == 1 and table.size == 2 * m + 1 and m > 0:
                return table[:m].copy(), table[m : 2 * m].copy(), float(table[-1])
        except (OSError, ValueError, EOFError):  # absent, unreadable, or not a table: build it
            pass
    x, c, err = _soe_search(order, n0, J, tol)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npy")
            np.save(tmp, np.concatenate([x, c, [err]]), allow_pickle=False)
            os.replace(tmp, path)  # atomic: a concurrent reader sees the old file or the whole new one
        except OSError as exc:
            log.debug("sum-of-exponentials cache not written (%s)", exc)
    return x, c, err


def _soe_search(order: float, n0: int, J: int, tol: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The quadrature search of :func:`soe_approximation` (no cache)."""
    from scipy.special import gamma, poch  # heavy; only to build an SOE operator

    js = np.unique(
        np.concatenate([np.arange(n0, min(J, 64) + 1), np.geomspace(n0, J, 2000).round().astype(np.int64)])
    )
    # w_j = Gamma(j - a) / (Gamma(-a) Gamma(j + 1)), without building the table up to J
    exact = poch(js + 1.0, -(1.0 + order)) / gamma(-order)
    best = None
    closest = None  # the most accurate candidate, when none reaches tol
    logx_js = js[None, :].astype(float)
    for m_gj, panel in ((5, 5.0), (4, 4.0), (4, 5.0), (5, 4.0), (6, 5.0)):
        for m_gl in range(8, 40):
            x, c = _soe_candidate(order, n0, J, m_gj, panel, m_gl)
            if best is not None and x.size >= best[0].size:
                break
            approx = (c[:, None] * np.exp(np.log(x)[:, None] * logx_js)).sum(axis=0)
            err = float(np.max(np.abs(approx - exact) / np.abs(exact)))
            if closest is None or err < closest[2]:
                closest = (x, c, err)
            if err <= tol:
                best = (x, c, err)
                break
    if best is not None:
        return best
    # a node x_l = exp(-y_l) near 1 is stored to about eps, so x_l^j is only good to ~j eps:
    # over very long horizons (J >~ 1e6 steps) that floor, not the quadrature, limits the accuracy
    floor = 100.0 * J * np.finfo(float).eps
    if closest is not None and closest[2] <= max(tol, floor):
        log.info(
            "sum of exponentials of order %g over %d steps: weight error %.1e (tol %.0e is below "
            "the floating-point floor %.1e)",
            order,
            J,
            closest[2],
            tol,
            floor,
        )
        return closest
    raise ValueError(
        f"no sum-of-exponentials approximation of order {order} reaches tol={tol} "
        f"over {J} steps; use a larger tol, a shorter horizon, or method 'gl'"
    )


# ---------------------------------------------------------------------------------------- operator
class FractionalOperator:
    """Riemann-Liouville D^order of a scalar signal sampled at t_k = k*h from t_0 = 0 (lower limit 0).

    order: in [-1, 1]; (-1, 0) an integral, (0, 1) a derivative, -1/0/1 exact integer cases.
    h: sampling step [s]. method: "gl", "l1" or "soe" (see the module docstring).
    capacity: initial history length of the full-memory methods (grows by doubling).
    horizon: [s] run length over which "soe" meets ``tol``; tol: relative accuracy of its weights.
    """

    def __init__(
        self,
        order: float,
        h: float,
        *,
        method: str = "gl",
        capacity: int = 20000,
        horizon: float = 1000.0,
        tol: float = 1e-10,
    ) -> None:
        order = float(order)
        if not (-1.0 <= order <= 1.0) or math.isnan(order):
            raise ValueError(
                f"fractional order={order!r} is outside [-1, 1] "
                "(valid: (-1, 0) integral, (0, 1) derivative, or exactly -1, 0, 1)"
            )
        if not (h > 0.0 and math.isfinite(h)):
            raise ValueError(f"fractional step h={h!r} s is not a positive finite number")
        if method not in METHODS:
            raise ValueError(f"fractional method={method!r} is not one of {METHODS}")
        if int(capacity) < 1:
            raise ValueError(f"fractional capacity={capacity!r} must be a positive integer")
        if not horizon > 0.0:
            raise ValueError(f"fractional horizon={horizon!r} s must be positive")
        if not 0.0 < tol < 1e-3:
            raise ValueError(f"fractional tol={tol!r} must be in (0, 1e-3)")
        self.order = order
        self.h = float(h)
        self.method = method
        self.capacity = int(capacity)
        self.horizon = float(horizon)
        self.tol = float(tol)
        self._scale = self.h ** (-order)  # h^-a
        if order in (-1.0, 0.0, 1.0):
            self.kind = "integer"
            self.update = {-1.0: self._update_sum, 0.0: self._update_identity, 1.0: self._update_difference}[
                order
            ]
        elif method == "soe":
            self.kind = "soe"
            self._setup_soe()
            self.update = self._update_soe
        else:
            self.kind = "full"
            self.update = self._update_full
        self.reset()

    # -- public ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the history: the next ``update`` is the sample at t_0 = 0."""
        self.k = 0  # number of samples pushed
        self._f0 = 0.0
        self._prev = 0.0
        self._acc = 0.0
        if self.kind == "full":
            self._cap = self.capacity
            self._buf = np.zeros(self._cap)
            self._w = self._weights(0, self._cap)
        elif self.kind == "soe":
            self._z[:] = 0.0
            self._warned = False

    def update(self, value: float) -> float:  # replaced per instance in __init__
        """Push f(t_k) and return (D^order f)(t_k)."""
        raise NotImplementedError

    @property
    def state_size(self) -> int:
        """Number of floats of history held (constant for "soe", grows for full memory)."""
        if self.kind == "full":
            return int(self._buf.size)
        if self.kind == "soe":
            return int(self._z.size)
        return 2

    @property
    def horizon_steps(self) -> int:
        """ "soe": the number of steps J over which the far-history weights meet ``tol``."""
        return self._J

    def soe_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """ "soe": (weight rows, one per ring phase, shape (n0, n0 + terms); nodes x_l), copies."""
        return np.array(self._rows), self._x.copy()

    # -- integer orders -----------------------------------------------------------------------------
    def _update_identity(self, value: float) -> float:
        self.k += 1
        return float(value)

    def _update_difference(self, value: float) -> float:
        value = float(value)
        out = (value - self._prev) / self.h
        self._prev = value
        self.k += 1
        return out

    def _update_sum(self, value: float) -> float:
        value = float(value)
        if self.method == "l1":  # trapezoid
            if self.k == 0:
                self._f0 = value
                out = 0.0
                self._acc = value
            else:
                self._acc += value
                out = self.h * (self._acc - 0.5 * (self._f0 + value))
        else:  # Grunwald-Letnikov of order -1: rectangle rule h sum_{j<=k} f_j
            self._acc += value
            out = self.h * self._acc
        self.k += 1
        return out

    # -- full memory ------------------------------------------------------------------------------
    def _weights(self, j0: int, n: int) -> np.ndarray:
        a = self.order
        if self.method == "gl":
            if j0 == 0:
                return gl_weights(a, n)
            return gl_weights(a, n, start=(j0, float(self._w[j0 - 1])))
        if a > 0.0:
            return l1_weights(a, n, j0)
        return trapezoid_weights(-a, n, j0)

    def _grow(self) -> None:
        old = self._cap
        new_cap = 2 * old
        buf = np.zeros(new_cap)
        buf[new_cap - old :] = self._buf
        self._buf = buf
        self._w = np.concatenate([self._w, self._weights(old, new_cap)])
        self._cap = new_cap

    def _update_full(self, value: float) -> float:
        value = float(value)
        n = self.k
        if n == self._cap:
            self._grow()
        cap = self._cap
        p = cap - 1 - n
        self._buf[p] = value  # newest first: buf[p:] = f_n, f_{n-1}, ..., f_0
        self.k = n + 1
        a = self.order
        s = _dot(self._w[: n + 1], self._buf[p:])
        if self.method == "gl":
            return self._scale * s
        if n == 0:
            self._f0 = value
            return value * self._scale / math.gamma(1.0 - a) if a > 0.0 else 0.0
        f0 = self._f0
        if a > 0.0:  # L1, Caputo part + the exact f_0 t^-a / Gamma(1-a)
            b_n = _power_delta_scalar(1.0 - a, float(n), 1.0)
            caputo = self._scale / math.gamma(2.0 - a) * (s - b_n * f0)
            return caputo + f0 * (n * self.h) ** (-a) / math.gamma(1.0 - a)
        g = -a  # product trapezoid for I^g
        p1 = g + 1.0
        nf = float(n)
        # a0_n = (n-1)^(g+1) - (n-1-g) n^g, written without cancellation
        a0 = nf**p1 * (math.expm1(p1 * math.log1p(-1.0 / nf)) + p1 / nf) if n > 1 else g
        c_n = _power_delta_scalar(p1, nf, 1.0) + _power_delta_scalar(p1, nf, -1.0)
        return self._scale / math.gamma(g + 2.0) * (s + (a0 - c_n) * f0)

    # -- sum of exponentials -------------------------------------------------------------------------
    def _setup_soe(self) -> None:
        n0 = _SOE_N0
        J = max(64, math.ceil(self.horizon / self.h))
        self._J = J
        x, c, _ = soe_approximation(self.order, n0, J, self.tol)
        self.soe_terms = int(x.size)
        w_local = gl_weights(self.order, n0)
        # One state vector z = [ring of the last n0 samples | V_l], V_l = sum_{j>=n0} x_l^(j-n0) f_{n-j},
        # so that V(n) = x V(n-1) + f_{n-n0} (a scalar forcing: two vector operations per step). One
        # weight row per ring phase i = n mod n0 (h^-a w_j on the ring, h^-a c_l x_l^n0 on V), so
        # that the result is a single dot product.
        rows = np.zeros((n0, n0 + x.size))
        for i in range(n0):
            for j in range(n0):
                rows[i, (i - j) % n0] = w_local[j]
            rows[i, n0:] = c * x**n0
        rows *= self._scale
        self._rows = [rows[i].copy() for i in range(n0)]
        self._x = x
        self._z = np.zeros(n0 + x.size)
        self._ring = self._z[:n0]
        self._V = self._z[n0:]
        self._n0 = n0

    def _update_soe_banked(self, value: float) -> float:
        # a member of a SoeBank: V was advanced by SoeBank.advance() for this step
        n = self.k
        if n + 1 != self._bank.n:
            raise RuntimeError(
                f"fractional operator (order {self.order:g}, soe bank): update of sample "
                f"{n} but the bank is at step {self._bank.n - 1}; exactly one update per "
                "operator after each SoeBank.advance()"
            )
        i = n % self._n0
        self._ring[i] = value
        self.k = n + 1
        return float(self._rows[i].dot(self._z))

    def _update_soe(self, value: float) -> float:
        n = self.k
        i = n % self._n0
        ring = self._ring
        old = ring[i]  # f_{n-n0} (0 before the ring is full)
        ring[i] = value
        V = self._V
        V *= self._x
        V += old
        self.k = n + 1
        if n > self._J and not self._warned:
            self._warned = True
            log.warning(
                "fractional operator (order %g, soe) ran past its horizon %g s: far-history "
                "weights now lose accuracy; raise horizon",
                self.order,
                self.horizon,
            )
        # ndarray.dot, not the @ operator: the same BLAS ddot (bit-identical), without the matmul
        # ufunc's dispatch (0.5 us against 1.2 us per call on 60-70 elements)
        return float(self._rows[i].dot(self._z))


class SoeBank:
    """The "soe" operators of one owner (an agent's observer and controller), advanced together.

    The far-history states of a "soe" operator, V(n) = x V(n-1) + f_{n-n0}, depend only on the sample
    n0 steps back, which is known before step n starts. ``advance()``, called once at the start of
    each step, updates the V of every operator of the bank in two numpy operations (a (n_ops, n_terms)
    array) instead of two per operator; each operator's ``update`` then only writes its sample into its
    ring and takes its dot product. The arithmetic is the same, element by element (the same products
    and sums, the dot product over the same contiguous row of the same length), so the results are
    bit-identical to standalone operators.

    Contract: after ``advance()`` at step n, every operator of the bank gets exactly one ``update``
    (the operators share the phase n mod n0); an operator pushed out of step raises RuntimeError.
    ``reset()`` resets the bank's step count (the owners reset their operators).

    Usage: ``bank.operator(order, h, method=..., **options)`` as an operator factory while the owners
    are built, then ``bank.finalize()`` (operators of other methods, or of integer order, are returned
    standalone and are not part of the bank).
    """

    def __init__(self) -> None:
        self._members: list[FractionalOperator] = []
        self._final = False
        self.n = 0  # steps advanced since reset
        self._Vb: np.ndarray | None = None

    def operator(self, order: float, h: float, method: str = "soe", **options) -> FractionalOperator:
        """A FractionalOperator; joins the bank if it is a fractional-order "soe" operator."""
        if self._final:
            raise RuntimeError("SoeBank.operator: the bank is finalized; build every operator first")
        op = FractionalOperator(order, h, method=method, **options)
        if op.kind == "soe":
            self._members.append(op)
        return op

    @property
    def members(self) -> tuple[FractionalOperator, ...]:
        """The operators of the bank, in the order they were built."""
        return tuple(self._members)

    @property
    def size(self) -> int:
        """Number of operators in the bank."""
        return len(self._members)

    def finalize(self) -> None:
        """Move the members' states into the bank's arrays and switch them to banked updates."""
        if self._final:
            return
        self._final = True
        ops = self._members
        if not ops:
            return
        n0 = _SOE_N0
        n_terms = max(op.soe_terms for op in ops)
        Z = np.zeros((len(ops), n0 + n_terms))
        # multiplier of the whole (contiguous) Z: 1 on the rings (x * 1.0 == x exactly), x_l on the
        # states, 0 on the padding of the operators with fewer terms (never read)
        X = np.zeros((len(ops), n0 + n_terms))
        X[:, :n0] = 1.0
        for r, op in enumerate(ops):
            m = op._z.size
            Z[r, :m] = op._z
            X[r, n0:m] = op._x
            op._z = Z[r, :m]  # a contiguous row view of the same length: the same ddot
            op._ring = op._z[:n0]
            op._V = op._z[n0:]
            op._bank = self
            op.update = _banked_update(op, self)
        self._flat = Z.reshape(-1)  # a view: Z is C-contiguous
        self._Xflat = X.reshape(-1)
        self._Vb = Z[:, n0:]
        self._cols = tuple(Z[:, i : i + 1] for i in range(n0))  # f_{n-n0} of every member, per phase
        # the forcing of V as one contiguous array of Z's shape: f_{n-n0} of each member broadcast
        # over its states (written each step), -0.0 on the rings: x + (-0.0) == x for every x, -0.0
        # and NaN included, so adding it leaves the rings bit for bit
        F = np.zeros((len(ops), n0 + n_terms))
        F[:, :n0] = -0.0
        self._Fflat = F.reshape(-1)
        self._Fstates = F[:, n0:]
        self._n0 = n0
        self._J = min(op._J for op in ops)
        self._ops = tuple(ops)
        self._warned = False

    def reset(self) -> None:
        """Back to step 0 (call after resetting the members' owners)."""
        self.n = 0
        self._warned = False

    def advance(self) -> None:
        """Start a step: update the far-history states of every member (before their ``update``)."""
        Vb = self._Vb
        if Vb is None:
            return
        n = self.n
        flat = self._flat
        # V <- x V: one contiguous product (the rings times 1.0); np.multiply with a positional out
        # is cheaper to call than the in-place operator (which passes out= as a keyword)
        _multiply(flat, self._Xflat, flat)
        # V <- V + f_{n-n0} of every member (0 before the rings fill): the same element-wise sums as
        # the broadcast ``Vb += column``, but that broadcast over a strided 2-D view goes through
        # numpy's general iterator (about 17,000 instructions per call); copying the column into the
        # forcing array and one contiguous add of the whole Z cost half as much
        self._Fstates[...] = self._cols[n % self._n0]
        _add(flat, self._Fflat, flat)
        self.n = n + 1
        if n > self._J and not self._warned:
            self._warned = True
            log.warning(
                "fractional operators (soe bank) ran past their horizon: far-history weights "
                "now lose accuracy; raise horizon"
            )


def _banked_update(op: FractionalOperator, bank: SoeBank):
    """``op._update_soe_banked`` as a closure over its arrays (the hot path: no attribute lookups).

    The same operations in the same order (the ring write, then the ddot of the same row view with
    the same state vector), so bit-identical; the arrays are only ever modified in place.
    """
    # the ring written through a memoryview of its doubles: the same C double stored (the float's
    # value) as numpy's item assignment, without its scalar dispatch (~800 instructions a write)
    ring, z, n0 = memoryview(op._ring), op._z, op._n0
    dots = tuple(row.dot for row in op._rows)

    def update(value: float) -> float:
        n = op.k
        if n + 1 != bank.n:
            return op._update_soe_banked(value)  # raises the out-of-step RuntimeError
        i = n % n0
        ring[i] = value
        op.k = n + 1
        return float(dots[i](z))

    return update


def make_operator(order: float, h: float, method: str = "gl", **options) -> FractionalOperator:
    """A ``FractionalOperator`` (same arguments; options: capacity, horizon, tol)."""
    return FractionalOperator(order, h, method=method, **options)
