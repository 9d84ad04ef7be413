"""The integrator in NumPy: the C kernel's scheme, vectorised over realizations.

Used when the compiled kernel is absent (no C compiler at install) or asked for with
``STICKSLIP_KERNEL=numpy``. Each step is one array operation per term for the whole batch: the
modal states are (mode, realization) arrays, the bit-speed sums run over the modes in their
order (one einsum: a product and a sum a mode; the coupled path of mud damping keeps the
kernel's four partial sums, ``csrc/lanes.h``'s ``sum``), and each implicit stage is a
safeguarded Newton solve over all realizations at once. The Newton solve iterates until every
realization has converged, each one frozen at its own convergence (the first iteration over the
whole batch, the rest over the realizations still iterating), so a realization's result does
not depend on the batch it is in: every operation is elementwise.

Same equations as the C kernel (``csrc/lanes.h``), other rounding: ``np.tanh`` for the
kernel's polynomial, products and sums where the kernel fuses multiply-adds, the sums' order,
the Newton guess's c ratio (H included here) and step (g / g'). So the bits differ from the C
kernel's (bit speeds agree to a few 1e-11 relative over 60 s on the field case), and a
campaign store records which kernel made it.
"""

from __future__ import annotations

import mmap

import numpy as np

from stickslip.model.bitrock.laws import peak_excess

try:  # einsum and count_nonzero without their Python wrappers (the same C functions)
    from numpy._core.multiarray import c_einsum as _einsum, count_nonzero as _cnz
except ImportError:  # pragma: no cover
    _einsum, _cnz = np.einsum, np.count_nonzero

SATURATED = 19.0  # np.tanh(x) == 1.0 in double precision for x >= 19
MAX_NEWTON = 80
HUGE_PAGE = 2 << 20

# the hot loops call the ufuncs with the output positional and constants as 0-d arrays: on
# 1,000 lanes a call is ~0.6 us, of which keyword parsing, an in-place operator's dispatch and
# a Python float's conversion are 50, 180 and 140 ns (the same operations on the same doubles)
_mul, _add, _sub, _div = np.multiply, np.add, np.subtract, np.divide
_abs, _le, _gt = np.absolute, np.less_equal, np.greater
_ZERO, _ONE, _TOL_SAT, _SAT = (np.array(v) for v in (0.0, 1.0, 1e-7, SATURATED))


def _arrays(rows, n):
    """Zeroed float arrays of ``rows[i]`` rows and n columns, one after the other in one
    buffer, on transparent huge pages where the system gives them (Linux, madvise): the modal
    updates pass over some 10 (mode, realization) arrays a step, and on 4 KB pages scattered
    over L2's sets they ran about 1.3x slower."""
    size = sum(rows) * n
    buf = None
    if hasattr(mmap, "MADV_HUGEPAGE") and size * 8 >= HUGE_PAGE // 4:
        try:
            region = mmap.mmap(-1, size * 8 + HUGE_PAGE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
            region.madvise(mmap.MADV_HUGEPAGE)
            buf = np.frombuffer(region, dtype=float)
            start = (-buf.ctypes.data) % HUGE_PAGE // 8
            buf = buf[start:start + size]
        except (OSError, ValueError, AttributeError):
            buf = None
    if buf is None:
        buf = np.zeros(size)
    ends = np.cumsum([0] + list(rows)) * n
    return [buf[a:b].reshape(r, n) for a, b, r in zip(ends[:-1], ends[1:], rows)]


def _sequential_einsum():
    """Whether einsum's sums of products over the first axis are the plain ones (a product and
    a sum a mode, in the modes' order, nothing fused): NumPy's own loops, so elementwise in the
    realizations and what _sum_list does on floats."""
    rng = np.random.default_rng(1)
    for n in (2, 37, 203):
        c, x = rng.standard_normal((13, n)), rng.standard_normal((13, n))
        acc, acc1 = c[0] * x[0], c[0, 0] * x[0]
        for i in range(1, 13):
            acc, acc1 = acc + c[i] * x[i], acc1 + c[i, 0] * x[i]
        if not (np.array_equal(_einsum("ij,ij->j", c, x), acc)
                and np.array_equal(_einsum("i,ij->j", c[:, 0].copy(), x), acc1)):
            return False
    return True


SEQUENTIAL = _sequential_einsum()


def _dot(coef, x, out):
    """out = sum over the modes (first axis) of coef x, one product and one sum a mode in the
    modes' order; coef a (mode,), (mode, 1) or (mode, realization) array. One einsum (half the
    cost of the product pass and _sum4's four additions), or where einsum's loops are not the
    plain ones the same operations one mode at a time."""
    if coef.ndim == 2 and coef.shape[1] == 1:
        coef = coef[:, 0]
    if SEQUENTIAL and x.shape[1] > 1:  # (one column is contiguous: einsum's dot loop, unrolled)
        return _einsum("i,ij->j" if coef.ndim == 1 else "ij,ij->j", coef, x, out=out)
    np.multiply(coef[0], x[0], out=out)
    for i in range(1, x.shape[0]):
        out += coef[i] * x[i]
    return out


def _sum_list(x):
    """_dot's sum over a list of floats (the products): the same additions in the same order."""
    acc = x[0]
    for v in x[1:]:
        acc = acc + v
    return acc


def _sum4(x):
    """Sum over the first axis (modes) in the C kernel's order: four partial sums
    y_j = x_j + x_{j+4} + ... (0.0 for a missing one), then (y0 + y2) + (y1 + y3); the partial
    sums four rows at a time. Elementwise, so the same bits for any number of realizations."""
    m = x.shape[0]
    if m < 4:
        y = [x[j] if j < m else 0.0 for j in range(4)]
        return (y[0] + y[2]) + (y[1] + y[3])
    y, start = (x[0:4] + x[4:8], 8) if m >= 8 else (x[0:4].copy(), 4)
    for i in range(start, m, 4):
        rows = min(4, m - i)
        y[:rows] += x[i:i + rows]
    return (y[0] + y[2]) + (y[1] + y[3])


def _bracket(w, lo, hi, g, wn, newton):
    """The safeguard of a Newton step: the bracket shrunk by the sign of g at w, and the next
    iterate (wn, or the bracket's midpoint where wn leaves it or g' <= 0)."""
    above = g > 0.0
    hi = np.where(above, w, hi)
    lo = np.where(above, lo, w)
    mid = 0.5 * (lo + hi)
    keep = (lo < wn) & (wn < hi) & newton
    return np.where(keep, wn, mid), lo, hi


def _newton(w, wbe, c, a1, a2, a3):
    """One Newton step on g(w) = w - wbe + c f(w), f = tanh(a1 w) + a2 w/(1 + a3 w^2): g, the
    next iterate, whether it converged, g' (1 where g' <= 0: a bisection) and where g' > 0."""
    x = a1 * w
    t = np.tanh(x)
    a3ww = a3 * (w * w)
    inv_d = 1.0 / (1.0 + a3ww)
    ad = a2 * inv_d
    g = (w - wbe) + c * (t + ad * w)
    gp = 1.0 + c * (a1 * (1.0 - t * t) + ad * (1.0 - a3ww) * inv_d)
    newton = gp > 0.0
    if newton.all():
        slope = gp
        step = g / gp
    else:
        slope = np.where(newton, gp, 1.0)
        step = np.where(newton, g / slope, 0.0)
    wn = w - step
    # stop at |s| < 1e-11 (1 + |w|) where tanh bends, 1e-7 where it is saturated (lanes.h, with
    # |wn| there); g == 0 gives s == 0: done at the root
    tol = np.where(np.abs(x) > SATURATED, 1e-7, 1e-11)
    done = (np.abs(step) <= tol * (1.0 + np.abs(w))) & newton
    return g, wn, done, slope, newton


def _iterate(w, lo, hi, wbe, c, a1, a2, a3, result, r, idx, iterations):
    """Newton iterations over the lanes idx from w in [lo, hi] (all arguments but result and r
    already taken at idx), each lane frozen at its own convergence: result and g' written at
    idx. The first iteration of _solve over every lane, the next ones over those not done."""
    for _ in range(iterations):
        g, wn, done, ri, newton = _newton(w, wbe, c, a1, a2, a3)
        r[idx] = ri
        if done.all():
            result[idx] = wn
            return
        result[idx[done]] = wn[done]
        keep = ~done
        idx = idx[keep]
        w, lo, hi = _bracket(w[keep], lo[keep], hi[keep], g[keep], wn[keep], newton[keep])
        wbe, c, a1, a2, a3 = wbe[keep], c[keep], a1[keep], a2[keep], a3[keep]
    result[idx] = w  # not converged: the last iterate


def _solve(wbe, c, guess, a1, a2, a3):
    """Root of w - wbe + c f(w) = 0 (c >= 0), bracketed by 0 and wbe, for every lane; and g'
    at each lane's last iterate (1 where nothing was iterated). The plain form of
    :meth:`_Solver.solve` (the same bits, tested)."""
    positive = wbe > 0.0
    lo = np.where(positive, 0.0, wbe)
    hi = np.where(positive, wbe, 0.0)
    w = np.minimum(np.maximum(guess, lo), hi)
    trivial = (wbe == 0.0) | (c == 0.0)  # nothing to iterate: w = wbe
    result, r = wbe.copy(), np.ones_like(wbe)
    idx = np.flatnonzero(~trivial)
    if idx.size:
        _iterate(w[idx], lo[idx], hi[idx], wbe[idx], c[idx], a1[idx], a2[idx], a3[idx], result, r,
                 idx, MAX_NEWTON + 1)
    return result, r


class _Solver:
    """_solve over a batch with the first Newton iteration in preallocated arrays: the same
    operations, so the same bits; the lanes not done after it go on in _iterate."""

    def __init__(self, n, a1, a2, a3):
        self.n, self.a1, self.a2, self.a3 = n, a1, a2, a3
        self.a1_sign = bool(np.all(a1 >= 0.0))
        self.x, self.t, self.s, self.d, self.h, self.g, self.e, self.u = np.empty((8, n))
        self.done, self.flag = np.empty(n, dtype=bool), np.empty(n, dtype=bool)

    def start(self, wbe, c, guess, positive, nonzero):
        """The guess clipped to the bracket, and the lanes with nothing to iterate (wbe == 0 or
        c == 0: w = wbe; None where there is none)."""
        trivial = None
        if positive:
            if not nonzero and _cnz(c) < self.n:
                trivial = c == 0.0
            w = np.maximum(guess, _ZERO)
            np.minimum(w, wbe, out=w)
        else:
            _mul(wbe, c, self.s)
            if _cnz(self.s) < self.n:  # (or wbe c underflows)
                trivial = (wbe == 0.0) | (c == 0.0)
            w = np.maximum(guess, np.minimum(wbe, 0.0))
            np.minimum(w, np.maximum(wbe, 0.0), out=w)
        return w, trivial

    def solve(self, wbe, c, guess, positive=False, nonzero=False):
        """_solve(wbe, c, guess, a1, a2, a3); ``positive``: every wbe > 0 (then the bracket is
        [0, wbe] everywhere), ``nonzero``: every c != 0 (known)."""
        w, trivial = self.start(wbe, c, guess, positive, nonzero)
        n, x, done, flag = self.n, self.x, self.done, self.flag
        _mul(self.a1, w, x)
        # every |a1 w| > 19 (x = a1 w >= 0): tanh(a1 w) is 1.0 (np.tanh's value there), and
        # the same operations with t = 1 give the same bits without tanh and its slope
        saturated = positive and self.a1_sign and _cnz(_gt(x, _SAT, flag)) == n
        wn, r, e = self.newton_saturated(w, wbe, c) if saturated else self.newton(w, wbe, c, positive)
        _le(_abs(self.h, self.u), self.d, done)  # |step| <= tol (1 + |wn|)
        # and g' > 0 (a Newton step)
        self.all_newton = _cnz(_gt(e, _ZERO, flag)) == n
        if not self.all_newton:
            done &= flag
        if trivial is not None:  # w = wbe, g' = 1
            done |= trivial
            np.copyto(wn, wbe, where=trivial)
            r[trivial] = 1.0
        if _cnz(done) < n:
            self.go_on(w, wbe, c, wn, r)
        return wn, r

    def newton(self, w, wbe, c, positive):
        """_newton's operations (the same order) from w = x / a1 (x in self.x): the next
        iterate, g' and g' (g in self.g, the step in self.h, the tolerance tol (1 + |w|) in
        self.d)."""
        a1, a2, a3 = self.a1, self.a2, self.a3
        x, t, s, d, h, g, e, u = self.x, self.t, self.s, self.d, self.h, self.g, self.e, self.u
        flag = self.flag
        np.tanh(x, t)
        _mul(_mul(w, w, s), a3, s)  # a3 w^2
        _div(_ONE, _add(s, _ONE, d), d)  # 1 / (1 + a3 w^2)
        _mul(a2, d, u)  # a2 / (1 + a3 w^2)
        _mul(_add(_mul(u, w, h), t, h), c, h)  # c (t + a2 w / (1 + a3 w^2))
        _add(_sub(w, wbe, g), h, g)  # g
        _mul(_sub(_ONE, _mul(t, t, e), e), a1, e)
        _mul(_mul(_sub(_ONE, s, s), u, s), d, s)
        e = _add(_mul(_add(e, s, e), c, e), _ONE)  # g'
        wn = _sub(w, _div(g, e, h))  # h: the step
        # _newton's tolerance: tol (1 + |w|), tol 1e-7 where |a1 w| > 19, 1e-11 elsewhere
        _gt(x if positive and self.a1_sign else _abs(x, s), _SAT, flag)  # (x = a1 w >= 0)
        _mul(_add(_abs(w, d), _ONE, d), np.where(flag, 1e-7, 1e-11), d)
        return wn, e, e

    def newton_saturated(self, w, wbe, c):
        """newton where every |a1 w| > 19 and w >= 0: t = 1, 1 - t^2 = 0 and tol = 1e-7 (the
        same operations on the same values but those)."""
        a2, a3 = self.a2, self.a3
        s, d, h, g, u = self.s, self.d, self.h, self.g, self.u
        _mul(_mul(w, w, s), a3, s)  # a3 w^2
        _div(_ONE, _add(s, _ONE, d), d)  # 1 / (1 + a3 w^2)
        _mul(a2, d, u)  # a2 / (1 + a3 w^2)
        _mul(_add(_mul(u, w, h), _ONE, h), c, h)  # c (t + a2 w / (1 + a3 w^2))
        _add(_sub(w, wbe, g), h, g)  # g
        _mul(_mul(_sub(_ONE, s, s), u, s), d, s)  # 0 + this: the same value
        e = _add(_mul(s, c, s), _ONE)  # g'
        wn = _sub(w, _div(g, e, h))  # h: the step
        _mul(_add(w, _ONE, d), _TOL_SAT, d)  # (|w| = w)
        return wn, e, e

    def go_on(self, w, wbe, c, wn, r):
        """_solve's next iterations (a bisection where g' <= 0) for the lanes not done after the
        first one from w: wn and r written there."""
        idx = np.flatnonzero(~self.done)
        w, wn_i = w[idx], wn[idx]
        newton = np.ones(idx.size, dtype=bool) if self.all_newton else self.flag[idx]
        if not newton.all():
            wn_i = np.where(newton, wn_i, w)
            r[idx] = np.where(newton, r[idx], 1.0)
        wbe = wbe[idx]
        lo, hi = np.minimum(wbe, 0.0), np.maximum(wbe, 0.0)  # 0 and wbe (wbe != 0)
        w, lo, hi = _bracket(w, lo, hi, self.g[idx], wn_i, newton)
        _iterate(w, lo, hi, wbe, c[idx], self.a1[idx], self.a2[idx], self.a3[idx], wn, r, idx, MAX_NEWTON)


class _Run:
    """One call's state: the modal coefficients, the lanes' parameters, the solves' memory."""

    def __init__(self, a):
        m, n = int(a["m"]), int(a["n_real"])
        dt, gamma, delta = a["dt"], a["gamma"], a["delta"]
        gdt = gamma * dt
        self.a, self.m, self.n, self.dt = a, m, n, dt
        per_real = bool(a.get("modal_per_real", 0))
        if per_real:  # each realization its own modes: (mode, realization) arrays
            tr = lambda x: np.ascontiguousarray(np.asarray(x, float).reshape(n, m).T)  # noqa: E731
            phi, omega, ratio, top_row = (tr(a[k]) for k in ("phi", "omega", "damping_ratio", "top_row"))
        else:
            phi, omega, ratio, top_row = a["phi"], a["omega"], a["damping_ratio"], a["top_row"]
        om2 = omega * omega
        txo = 2.0 * ratio * omega
        kick = gdt * phi
        kick3 = dt * (1.0 - gamma) * phi
        c1 = phi * (1.0 - gdt * txo)
        c2 = -phi * (gdt * om2)
        dd, dr = dt * delta, dt * (1.0 - delta)
        e1q, e1v = -om2, -txo
        v2q, v2v = gdt * e1q, 1.0 + gdt * e1v
        e2q, e2v = -om2 - txo * v2q, -om2 * gdt - txo * v2v
        col = lambda x: np.ascontiguousarray(x, dtype=float).reshape(m, -1 if per_real else 1)  # noqa: E731
        self.phi, self.kick, self.kick3, self.c1, self.c2 = map(col, (phi, kick, kick3, c1, c2))
        self.om2, self.txo, self.top_row = col(om2), col(txo), col(top_row)
        self.bq, self.bv = col(dd * e1q + dr * e2q), col(1.0 + dd * e1v + dr * e2v)
        self.qq, self.qv = col(1.0 + dr * v2q), col(dd + dr * v2v)
        cv = dt * (1.0 - delta) * txo * kick - kick3
        self.cv, self.cq = col(cv), col(-dt * (1.0 - delta) * kick)
        self.dd, self.dr, self.gdt = dd, dr, gdt
        # the coefficients of the sums alpha3 = sum phi base and alpha2 = sum c1 v + c2 q (_dot)
        self.phi_dot, self.c12 = self.phi, np.concatenate((self.c1, self.c2))
        if not _coupled(a) and m * n <= 2_000_000:
            # the folded step's coefficients spread over the realizations: a product of two
            # (mode, realization) arrays runs at about twice the speed of a broadcast one
            for key in ("kick", "bq", "bv", "qq", "qv", "cv", "cq", "top_row"):
                setattr(self, key, np.ascontiguousarray(np.broadcast_to(getattr(self, key), (m, n))))
        if per_real:  # the sums of the shared case, one realization (column) at a time
            self.cg = gdt * np.array([np.sum(phi[:, r] * phi[:, r]) for r in range(n)])
            self.beta2 = -np.array([np.sum(kick[:, r] * c1[:, r]) for r in range(n)])
            self.beta3 = np.array([np.sum(phi[:, r] * cv[:, r]) for r in range(n)])
            self.top_bit = np.asarray(a["top_bits"], float).reshape(n)
        else:
            self.cg = gdt * float(np.sum(phi * phi))
            self.beta2 = -float(np.sum(kick * c1))
            self.beta3 = float(np.sum(phi * cv))
            self.top_bit = float(a["top_bit"])
        self.inv_cg = 1.0 / self.cg
        self.inv_cg_0d = np.asarray(self.inv_cg, float)  # (a 0-d array for the ufuncs)
        # the lanes' parameters
        self.a0, self.a1, self.a2, self.a3 = (np.asarray(a[k], float) for k in ("a0", "a1", "a2", "a3"))
        self.g1, self.g2, self.visc = np.asarray(a["g1"], float), np.asarray(a["g2"], float), np.asarray(a["visc"], float)
        ratio, tau = np.asarray(a["static_ratio"], float), np.asarray(a["tau"], float)
        self.t_static = ratio * (self.a0 * (1.0 + peak_excess(self.a2, self.a3)))
        self.static_lane = ratio > 1.0
        self.any_static = bool(self.static_lane.any())
        self.hyst_on = self.g1 != 0.0
        # the hysteresis's acceleration relaxes towards the last step's by lag_relax a step
        self.relax = np.broadcast_to(np.asarray(a.get("lag_relax", 1.0), float), (self.n,))
        self.keep_hyst = 1.0 - self.relax
        self.mu2 = gdt / (tau + gdt)
        self.mu3 = (dt - gdt) / (tau + dt - gdt)
        self.inv2 = 1.0 / (1.0 + self.cg * self.mu2 * self.visc)
        self.inv3 = 1.0 / (1.0 + self.cg * self.mu3 * self.visc)
        self.factor = np.ascontiguousarray(np.asarray(a["factor"], float).reshape(n, -1).T)  # (n_factor, n)
        self.factor_diff = np.diff(self.factor, axis=0)
        self.escale = np.asarray(a["extra_scale"], float)
        self.extra_damping = np.asarray(a["extra_damping"], float).reshape(m, m)
        self.extra_force = col(a["extra_force"])
        # the last solve (for the next one's guess) and the static-friction state
        top = float(a["top_speed"])
        self.last_w, self.last_wbe = np.full(n, top), np.full(n, top)
        self.last_slope = np.ones(n)
        self.stuck = np.zeros(n, dtype=bool)
        # c without H: cg mu a0 inv (x the torque factor); with a constant factor also the
        # ratio of this stage's to the last stage's (the Newton guess)
        self.scale_k = {2: self.cg * self.mu2 * self.a0 * self.inv2, 3: self.cg * self.mu3 * self.a0 * self.inv3}
        self.last_c, self.last_nonzero = None, False
        if self.factor.shape[0] == 1:
            for key in (2, 3):
                self.scale_k[key] = self.scale_k[key] * self.factor[0]
        self.scale_nonzero = bool(self.scale_k[2].all() and self.scale_k[3].all())  # c != 0 but where H = 0
        self.alive = np.ones(n, dtype=bool)
        self.all_alive = True
        self.solver = _Solver(n, self.a1, self.a2, self.a3)
        # the top drive (0 stiff, 1 PI, 2 measured speed): its modal row, gains, speed series
        self.drive = int(a.get("drive", 0))
        if self.drive:
            self.dphi = tr(a["drive_phi"]) if per_real else col(a["drive_phi"])
            self.kp, self.ki = np.asarray(a["drive_kp"], float), np.asarray(a["drive_ki"], float)
            self.dspeed, self.ddt = np.asarray(a["drive_speed"], float), float(a["drive_dt"])
            if self.drive == 2:
                self.last_w = np.full(n, self.top_at(0.0))
                self.last_wbe = self.last_w.copy()

    def top_at(self, t):
        """The top speed at time t: the set point, or the measured series (linear between
        samples, held after the last)."""
        if self.drive != 2:
            return float(self.a["top_speed"])
        x = t / self.ddt
        j = int(x)
        if j >= self.dspeed.size - 1:
            return float(self.dspeed[-1])
        return float(self.dspeed[j] + (x - j) * (self.dspeed[j + 1] - self.dspeed[j]))

    def top_acceleration_at(self, t):
        """The slope of the measured speed series on the sample interval that holds t."""
        j = int(t / self.ddt)
        if j >= self.dspeed.size - 1:
            return 0.0
        return float((self.dspeed[j + 1] - self.dspeed[j]) / self.ddt)

    def drive_terms(self, q, v, t, torque0):
        """What the top drive subtracts from the modal accelerations at (q, v, t), and the PI
        drive's torque (None for a measured speed): ``-phi_top T_m`` with
        ``T_m = T_0 - kp sum(phi_top v) - ki sum(phi_top q)`` (the speed error is
        ``-phi_top v``, its integral ``-phi_top q``), or ``Gamma a_top(t)``."""
        if self.drive == 1:
            motor = (torque0 - self.kp * _sum4(self.dphi * v)) - self.ki * _sum4(self.dphi * q)
            return -self.dphi * motor, motor
        return self.dphi * self.top_acceleration_at(t), None

    def factor_at(self, t):
        """The torque factor at time t (linear between samples, held after the last); None
        where it is constant (already in scale_k)."""
        nf = self.factor.shape[0]
        if nf == 1:
            return None
        x = t / self.a["factor_dt"]
        j = int(x)
        if j >= nf - 1:
            return self.factor[nf - 1]
        return self.factor[j] + (x - j) * self.factor_diff[j]

    def stage(self, wb, wbe, which, hyst, fac, hyst_plus=None, hyst_plus_nonzero=False):
        """One implicit stage (lanes.h's stage), ``which`` 2 or 3: the bit torque and speed;
        ``hyst_plus`` max(1 + hyst, 0) (None: computed here where needed), with
        ``hyst_plus_nonzero`` where it is known to be nonzero everywhere."""
        scale = self.scale_k[which] if fac is None else self.scale_k[which] * fac
        # c = scale H, H = max(1 + sign(w) g1 tanh(g2 a), 0) with sign(0) = 0: H = 1
        positive = _cnz(_gt(wbe, _ZERO, self.solver.flag)) == self.n  # (False for a NaN)
        if hyst is None:
            c = scale
        elif positive:  # sign(wbe) = 1: H = max(1 + hyst, 0)
            if hyst_plus is None:
                hyst_plus, hyst_plus_nonzero = np.maximum(hyst + 1.0, 0.0), False
            c = _mul(hyst_plus, scale)
        else:
            c = np.sign(wbe)
            c *= hyst
            c += 1.0
            np.maximum(c, 0.0, out=c)
            c *= scale
        if self.any_static:
            hold = self.stuck & (np.abs(wb) <= self.cg * self.t_static)
            self.stuck = hold
        # the guess: a Newton step from the last root with the last slope, c f(last root)
        # taken as (c / c_last) (wbe_last - w_last) (lanes.h's stage has the ratio of the
        # scales, without H: with H's change from step to step, a third of the solves
        # needed a second iteration on some lane, with it a twentieth)
        nonzero = (fac is None and self.scale_nonzero and (hyst is None or hyst_plus_nonzero))
        last_w = self.last_w
        guess = _sub(last_w, wbe)
        if self.last_c is not None:  # (the first solve: no last equation)
            moved = _sub(self.last_wbe, last_w)
            _add(guess, _mul(moved, self.ratio(c), moved), guess)
        _sub(last_w, _div(guess, self.last_slope, guess), guess)
        w, self.last_slope = self.solver.solve(wbe, c, guess, positive, nonzero)
        self.last_w, self.last_wbe, self.last_c, self.last_nonzero = w, wbe, c, nonzero
        torque = _sub(wb, w)
        _mul(torque, self.inv_cg_0d, torque)
        if self.any_static:
            torque = np.where(hold, wb * self.inv_cg, torque)
            w = np.where(hold, 0.0, w)
        if not self.all_alive:
            torque = np.where(self.alive, torque, 0.0)
        return torque, w

    def ratio(self, c):
        """c / c_last, 0 where c_last == 0 (the same division either way)."""
        last = self.last_c
        if self.last_nonzero or (np.shape(last) == (self.n,) and _cnz(last) == self.n):
            return _div(c, last)  # (the where= form's doubles; broadcast_to costs ~10 us a call)
        last = np.broadcast_to(last, np.shape(c))
        return np.divide(c, last, out=np.zeros(np.shape(c)), where=last != 0.0)

    def extra_terms(self, v):
        """escale (extra_force + extra_damping v), the sum over j in order (lanes.h)."""
        acc = np.broadcast_to(self.extra_force, v.shape)
        for j in range(self.m):
            acc = acc + self.extra_damping[:, j:j + 1] * v[j]
        return acc * self.escale


def _coupled(a) -> bool:
    """Whether a call runs the coupled step (mud damping, or the modal state asked for) rather
    than the folded one (none, or a top drive alone: its terms fold, docs/top_drive.md)."""
    if not a["has_extra"]:
        return False
    if not int(a.get("drive", 0)) or a.get("out_modal") is not None:
        return True
    return bool(np.any(np.asarray(a["extra_damping"]) != 0.0) or np.any(np.asarray(a["extra_force"]) != 0.0))


def _mode_sum(x, y):
    """The sum over the modes of x y, lane by lane (x, y (mode, 1) or (mode, realization)):
    one product and one sum a mode in their order."""
    prod = np.ascontiguousarray(np.broadcast_to(x * y, np.broadcast_shapes(x.shape, y.shape)))
    return _dot(np.ones(prod.shape[0]), prod, np.empty(prod.shape[1]))


class _Fold:
    """A top drive's terms folded into the decoupled step (the C kernel's fold, docs/top_drive.md),
    psi the drive's modal row: each explicit stage adds psi Tm to the modal accelerations, Tm the
    PI drive's motor torque T0 - kp psi.v - ki psi.q or a measured top's -a_top(t). The end of
    step states gain psi (d1 Tm1 + dr Tm2) and dr gdt psi Tm1 (d1 = dd - dr gdt txo), the bit
    speeds' sums gdt (phi.psi) Tm1 (stage 2) and (phi.psi d1) Tm1 + dr (phi.psi) Tm2 (stage 3);
    with the PI drive's feedback both bit speeds stay affine in the last stage torque, with the
    per-lane slopes beta2 + gdt (phi.psi) kp (psi.kick) and beta3 + dr (phi.psi) kp (psi.kick)."""

    def __init__(self, R, torque0):
        psi, gdt, dr = R.dphi, R.gdt, R.dr
        kick = gdt * R.phi  # (R.kick, not spread)
        self.R, self.pi = R, R.drive == 1
        self.psi_d1 = psi * (R.dd - dr * gdt * R.txo)
        self.psi_dr, self.psi_q = psi * dr, psi * (dr * gdt)
        self.pp = _mode_sum(R.phi, psi)  # phi.psi
        self.pp_d1 = _mode_sum(R.phi, self.psi_d1)
        self.beta2, self.beta3 = np.asarray(R.beta2, float), np.asarray(R.beta3, float)
        if self.pi:
            self.t0, kp = torque0, R.kp
            self.pk = _mode_sum(psi, kick)  # psi.kick
            self.psi_tk = _mode_sum(psi * (gdt * R.txo), kick)
            self.gdt_pp2 = gdt * _mode_sum(psi, psi)
            self.c_v, self.c_tv, self.c_oq = psi, psi * (gdt * R.txo), psi * (gdt * R.om2)
            self.beta2 = R.beta2 + gdt * self.pp * kp * self.pk
            self.beta3 = R.beta3 + dr * self.pp * kp * self.pk
            n = R.n
            self.s_vp, self.s_q, self.s_tvp, self.s_oq = (np.empty(n) for _ in range(4))

    def end_sums(self, state, m):
        """The PI drive's sums over the end of step states [vp; q] (vp before the kick)."""
        vp, q = state[:m], state[m:]
        _dot(self.c_v, vp, self.s_vp)
        _dot(self.c_v, q, self.s_q)
        _dot(self.c_tv, vp, self.s_tvp)
        _dot(self.c_oq, q, self.s_oq)

    def motor1(self, t, kicked):
        """Tm1, the drive's torque at the step's start (t), after the kick of the last torque."""
        if not self.pi:
            return -self.R.top_acceleration_at(t)
        R = self.R
        return self.t0 - R.kp * (self.s_vp - self.pk * kicked) - R.ki * self.s_q

    def alpha2(self, t):
        """What the drive adds to alpha2 for the step starting at t (the end sums taken)."""
        if not self.pi:
            return self.pp * (self.R.gdt * -self.R.top_acceleration_at(t))
        R = self.R
        return (self.R.gdt * self.pp) * (self.t0 - (R.kp * self.s_vp + R.ki * self.s_q))

    def motor2_affine(self, tm1, kicked, t2):
        """Tm2 without its stage-2 torque term (A2; the measured top's -a_top(t2), t2 the stage's
        time (n + gamma) dt, as lanes.h writes it: n dt + gamma dt can be an ulp off and on the
        other side of a sample)."""
        if not self.pi:
            return -self.R.top_acceleration_at(t2)
        R, gdt = self.R, self.R.gdt
        s_v = self.s_vp - self.pk * kicked
        s_tv = self.s_tvp - self.psi_tk * kicked
        return self.t0 - R.kp * ((s_v - s_tv - self.s_oq) + self.gdt_pp2 * tm1) - R.ki * (self.s_q + gdt * s_v)

    def motor2(self, a2, torque2):
        return a2 + self.R.kp * self.pk * torque2 if self.pi else a2

    def alpha3(self, tm1, a2):
        return self.pp_d1 * tm1 + (self.R.dr * self.pp) * a2

    def add_terms(self, vp, q, tm1, tm2, tmp):
        """The end of step states' drive terms added in place."""
        if self.pi:
            _add(vp, _mul(self.psi_d1, tm1, tmp), vp)
            _add(vp, _mul(self.psi_dr, tm2, tmp), vp)
            _add(q, _mul(self.psi_q, tm1, tmp), q)
        else:
            _add(vp, self.psi_d1 * tm1 + self.psi_dr * tm2, vp)
            _add(q, self.psi_q * tm1, q)

    def top_outputs(self, t, torque3, top):
        """The top speed and torque at the end of the step (t) from the end sums."""
        if not self.pi:
            return np.full(self.R.n, self.R.top_at(t)), None
        R = self.R
        s_v = self.s_vp - self.pk * torque3
        return top + s_v, self.t0 - R.kp * s_v - R.ki * self.s_q


def _diverged(R, status, w3, a_new, limit):
    """The lanes this step lost (speed beyond ``limit`` or NaN, acceleration not finite):
    status 1 and no longer alive; None when none."""
    bad = R.alive & ~((np.abs(w3) <= limit) & (np.abs(a_new) <= np.finfo(float).max))
    if not bad.any():
        return None
    status[bad] = 1
    R.alive = R.alive & ~bad
    R.all_alive = False
    return bad


def _kept(R, news, olds):
    """The step's values kept for the next: the new ones where a lane of run ``R`` is alive
    (a None new value: None; a None old one: the new)."""
    if R.all_alive:
        return tuple(news)
    return tuple(None if new is None else new if old is None else np.where(R.alive, new, old)
                 for new, old in zip(news, olds))


def _forget(R, bad):
    """The solves' memory of the ``bad`` lanes (diverged: restarted from rest) cleared."""
    R.last_w = np.where(bad, 0.0, R.last_w)
    R.last_wbe = np.where(bad, 0.0, R.last_wbe)
    if R.last_c is not None:
        R.last_c, R.last_nonzero = np.where(bad, 0.0, R.last_c), False
    R.last_slope = np.where(bad, 1.0, R.last_slope)


def run(**a) -> None:
    """Integrate ``a["n_real"]`` realizations; the arguments of :func:`stickslip.solver.kernel.run`
    (outputs written in place). Without mud damping a batch runs in :func:`_integrate_decoupled`
    (in place; with the stiff drive the bits of :func:`_integrate`'s plain loop; a top drive
    folded in, which agrees with _integrate's coupled step to rounding) and one
    realization on Python floats (:func:`_integrate_one`): the same IEEE operations in the same
    order, so the same bits as in a batch, at a fifth of the array code's per-step overhead."""
    with np.errstate(all="ignore"):
        if _coupled(a):
            _integrate(a)
        elif int(a["n_real"]) == 1:
            _integrate_one(a)
        else:
            _integrate_decoupled(a)


def _integrate(a) -> None:
    R = _Run(a)
    m, n, dt = R.m, R.n, R.dt
    n_steps, n_out, out_dt = int(a["n_steps"]), int(a["n_out"]), float(a["out_dt"])
    gamma, top, top_bit = float(a["gamma"]), float(a["top_speed"]), R.top_bit
    extra = bool(a["has_extra"])
    drive = R.drive
    outs = (a["out_speed"], a["out_torque"], a["out_acc"], a["out_top"])
    if drive:
        outs = outs + (a["out_top_speed"],)
    modal_out = a.get("out_modal")  # (n, n_out, 2, m): q and v at the samples (tests)
    status = a["status"]
    cg, inv_cg, beta2, beta3 = R.cg, R.inv_cg, R.beta2, R.beta3
    # the start: rigid rotation at the top speed, the reversible torque at that speed
    top0 = R.top_at(0.0)
    f0 = np.tanh(R.a1 * top0) + R.a2 * top0 / (1.0 + R.a3 * top0 * top0)
    t_old = R.a0 * R.factor[0] * f0 + R.visc * top0
    torque0 = t_old.copy()  # a PI drive starts at the starting bit torque
    top_old = torque0.copy() if drive == 1 else top_bit * t_old
    w_old, a_old = np.full(n, top0), np.zeros(n)
    a_hyst = np.zeros(n)
    firsts = (w_old, t_old, a_old, top_old) + ((np.full(n, top0),) if drive else ())
    for out, first in zip(outs, firsts):
        out[:, 0] = first
    if modal_out is not None:
        modal_out[:, 0] = 0.0
    speed_old = np.full(n, top0)
    q_old, v_old = np.zeros((m, n)), np.zeros((m, n))
    q, vp = np.zeros((m, n)), np.zeros((m, n))
    # work arrays of the modal updates (mode, realization), reused every step
    v, base, qb, tmp = (np.empty((m, n)) for _ in range(4))
    torque3, w3, kicked = t_old.copy(), np.full(n, top0), np.zeros(n)
    k2 = (beta2 - cg * (1.0 - R.mu2)) * inv_cg
    k3 = (beta3 - cg * (1.0 - R.mu3)) * inv_cg
    slope2, slope3 = k2 * R.inv2, k3 * R.inv3
    alpha2 = p2 = None
    any_hyst = bool(R.hyst_on.any())
    limit = float(a["speed_limit"])
    k = 1
    for step in range(n_steps):
        if not R.all_alive and not R.alive.any():
            break
        hyst = None
        if any_hyst:
            hyst = R.g1 * np.tanh(R.g2 * a_hyst)
            if not R.hyst_on.all():
                hyst = np.where(R.hyst_on, hyst, 0.0)
        fac2 = R.factor_at((step + gamma) * dt)
        fac3 = R.factor_at((step + 1) * dt)
        np.multiply(R.kick, kicked, out=tmp)
        np.subtract(vp, tmp, out=v)
        if not extra:
            # lanes.h's block: wb2 = alpha2 + beta2 T3, wbe affine in the last root
            if step == 0:
                alpha2 = top + _dot(R.c12, np.concatenate((vp, q)), np.empty(n))
            wb = alpha2 + beta2 * kicked
            if step == 0:
                wbe = (wb - cg * (1.0 - R.mu2) * torque3) * R.inv2
            else:
                wbe = p2 - slope2 * w3
                if not R.all_alive:
                    wbe = np.where(R.alive, wbe, 0.0)
            np.multiply(R.bq, q, out=base)
            np.multiply(R.bv, v, out=tmp)
            base += tmp
            np.multiply(R.qq, q, out=qb)
            np.multiply(R.qv, v, out=tmp)
            qb += tmp
            alpha3 = top + _dot(R.phi_dot, base, np.empty(n))
            p3 = (alpha3 + k3 * wb) * R.inv3
            torque2, w2 = R.stage(wb, wbe, 2, hyst, fac2)
            wb = alpha3 + beta3 * torque2
            wbe3 = p3 - slope3 * w2
            if not R.all_alive:
                wbe3 = np.where(R.alive, wbe3, 0.0)
            np.multiply(R.cv, torque2, out=tmp)
            np.add(base, tmp, out=vp)
            np.multiply(R.cq, torque2, out=tmp)
            np.add(qb, tmp, out=q)
            alpha2 = top + _dot(R.c12, np.concatenate((vp, q)), np.empty(n))
        else:  # mud damping or a top drive: the modes coupled (a full matrix, the drive's row)
            e1v = -R.om2 * q - R.txo * v - R.extra_terms(v)
            if drive:
                e1v = e1v - R.drive_terms(q, v, step * dt, torque0)[0]
            q2 = q + R.gdt * v
            v2 = v + R.gdt * e1v
            wb = R.top_at((step + gamma) * dt) + _sum4(R.phi * v2)
            torque2, w2 = R.stage(wb, (wb - cg * (1.0 - R.mu2) * torque3) * R.inv2, 2, hyst, fac2)
            v2 = v2 - R.kick * torque2
            e2v = -R.om2 * q2 - R.txo * v2 - R.extra_terms(v2)
            if drive:
                e2v = e2v - R.drive_terms(q2, v2, (step + gamma) * dt, torque0)[0]
            q = q + (R.dd * v + R.dr * v2)
            vp = (v + (R.dd * e1v + R.dr * e2v)) - R.kick3 * torque2
            wb = R.top_at((step + 1) * dt) + _sum4(R.phi * vp)
            wbe3 = (wb - cg * (1.0 - R.mu3) * torque2) * R.inv3
        torque3, w3 = R.stage(wb, wbe3, 3, hyst, fac3)
        if not extra:
            p2 = (alpha2 + k2 * wb) * R.inv2
        if R.any_static:
            R.stuck |= R.alive & R.static_lane & (np.abs(w3) < 1e-3)
        # end of step: divergence, output samples (linear in time), the step's values kept
        t_new = (step + 1) * dt
        a_new = (w3 - w_old) * (1.0 / dt)
        bad = None
        if not (np.abs(w3) <= limit).all():  # False for NaN; then a_new is not finite either
            bad = _diverged(R, status, w3, a_new, limit)
        # the top torque: where this step or the next one holds an output sample
        wanted = k < n_out and k * out_dt <= (t_new + dt) * (1.0 + 1e-12)
        top_acc = top_bit * torque3 + _sum4(R.top_row * q) if wanted else None
        speed_new = None
        if modal_out is not None or (drive and wanted):
            v_end = vp - R.kick * torque3
        if drive and (wanted or modal_out is not None):
            if drive == 1:  # the top speed and the drive's torque at the end of the step
                speed_new = top + _sum4(R.dphi * v_end)
                top_acc = R.drive_terms(q, v_end, t_new, torque0)[1]
            else:
                speed_new = np.full(n, R.top_at(t_new))
        if k < n_out and k * out_dt <= t_new * (1.0 + 1e-12):
            rows = slice(None) if R.all_alive else R.alive
            news = (w3, torque3, a_new, top_acc) + ((speed_new,) if drive else ())
            olds = (w_old, t_old, a_old, top_old) + ((speed_old,) if drive else ())
            while k < n_out and k * out_dt <= t_new * (1.0 + 1e-12):
                theta = (k * out_dt - step * dt) / dt
                for out, old, new in zip(outs, olds, news):
                    out[rows, k] = (old + theta * (new - old))[rows]
                if modal_out is not None:
                    modal_out[:, k, 0] = (q_old + theta * (q - q_old)).T
                    modal_out[:, k, 1] = (v_old + theta * (v_end - v_old)).T
                k += 1
        if modal_out is not None:
            q_old, v_old = q.copy(), v_end
        if speed_new is not None:
            speed_old = speed_new
        w_old, t_old, a_old, top_old, a_hyst = _kept(
            R, (w3, torque3, a_new, top_acc, R.relax * a_new + R.keep_hyst * a_hyst),
            (w_old, t_old, a_old, top_old, a_hyst))
        if bad is not None:  # a diverged lane restarts from rest, its outputs no longer written
            torque3 = np.where(bad, 0.0, torque3)
            q = np.where(bad, 0.0, q)
            vp = np.where(bad, 0.0, vp)
            _forget(R, bad)
        kicked = torque3


def _integrate_decoupled(a) -> None:
    """_integrate without mud damping (lanes.h's block: the modes uncoupled), the modal updates
    in place in preallocated arrays: the same operations, so the same bits; a top drive's terms
    folded in (_Fold)."""
    R = _Run(a)
    m, n, dt = R.m, R.n, R.dt
    n_steps, n_out, out_dt = int(a["n_steps"]), int(a["n_out"]), float(a["out_dt"])
    gamma, top, top_bit = float(a["gamma"]), float(a["top_speed"]), R.top_bit
    drive = R.drive
    outs = (a["out_speed"], a["out_torque"], a["out_acc"], a["out_top"])
    if drive:
        outs = outs + (a["out_top_speed"],)
    status = a["status"]
    cg, inv_cg = R.cg, R.inv_cg
    # the start: rigid rotation at the top speed, the reversible torque at that speed
    top0 = R.top_at(0.0)
    f0 = np.tanh(R.a1 * top0) + R.a2 * top0 / (1.0 + R.a3 * top0 * top0)
    t_old = R.a0 * R.factor[0] * f0 + R.visc * top0
    top_old = t_old.copy() if drive == 1 else top_bit * t_old  # (a PI drive: its torque)
    w_old, a_old = np.full(n, top0), np.zeros(n)
    speed_old = np.full(n, top0)
    a_hyst = np.zeros(n)
    for out, first in zip(outs, (w_old, t_old, a_old, top_old, speed_old)):
        out[:, 0] = first
    # the modal states, work arrays and (spread) coefficients in one buffer: vp and q stacked
    # (the sum of alpha2 over both in one _dot)
    fold = _Fold(R, t_old.copy()) if drive else None
    names = ("kick", "bq", "bv", "qq", "qv", "cv", "cq")
    spread = [(R, key) for key in names if getattr(R, key).shape == (m, n)]
    if drive == 1 and m * n <= 2_000_000:  # (the PI drive's outer products; a measured top's
        spread += [(fold, key) for key in ("psi_d1", "psi_dr", "psi_q")]  # terms are columns)
    arena = _arrays([2 * m] + [m] * (2 + len(spread)), n)
    state, base, tmp = arena[:3]  # vp, q start at 0; base, tmp reused every step
    vp, q = state[:m], state[m:]
    for (owner, key), into in zip(spread, arena[3:]):
        np.copyto(into, getattr(owner, key))
        setattr(owner, key, into)  # the copy only
    kick, bq, bv, qq, qv, cv, cq = (getattr(R, key) for key in names)
    phi, c12, alpha2, alpha3, tmp1 = R.phi_dot, R.c12, np.empty(n), np.empty(n), np.empty(n)
    limit, inv_dt = float(a["speed_limit"]), np.asarray(1.0 / dt)
    torque3, w3, kicked = t_old.copy(), np.full(n, top0), np.zeros(n)
    beta2, beta3 = (R.beta2, R.beta3) if fold is None else (fold.beta2, fold.beta3)
    k2 = (beta2 - cg * (1.0 - R.mu2)) * inv_cg
    k3 = (beta3 - cg * (1.0 - R.mu3)) * inv_cg
    inv2, inv3 = R.inv2, R.inv3
    slope2, slope3 = k2 * inv2, k3 * inv3
    # the step's scalars as 0-d arrays (arrays where per realization) for the ufuncs
    top_a, beta2, beta3, k2, k3, inv2, inv3, slope2, slope3 = (
        np.asarray(x, float) for x in (top, beta2, beta3, k2, k3, inv2, inv3, slope2, slope3))
    tops = (lambda t: np.asarray(R.top_at(t))) if drive == 2 else (lambda t: top_a)
    _add(_dot(c12, state, alpha2), tops(gamma * dt), alpha2)
    if fold is not None:
        if fold.pi:
            fold.end_sums(state, m)
        _add(alpha2, fold.alpha2(0.0), alpha2)
    p2 = None
    any_hyst, all_hyst = bool(R.hyst_on.any()), bool(R.hyst_on.all())
    k = 1
    for step in range(n_steps):
        if not R.all_alive and not R.alive.any():
            break
        hyst = hyst_plus = None
        hyst_plus_nonzero = False
        if any_hyst:
            hyst = _mul(np.tanh(_mul(R.g2, a_hyst, tmp1), tmp1), R.g1)
            if not all_hyst:
                hyst = np.where(R.hyst_on, hyst, 0.0)
            hyst_plus = np.maximum(_add(hyst, _ONE), _ZERO)
            hyst_plus_nonzero = _cnz(hyst_plus) == n
        t_new = (step + 1) * dt
        fac2 = R.factor_at((step + gamma) * dt)
        fac3 = R.factor_at(t_new)
        # lanes.h's block: wb2 = alpha2 + beta2 T3, wbe affine in the last root
        _sub(vp, _mul(kick, kicked, tmp), vp)  # v
        wb = _add(_mul(beta2, kicked), alpha2)
        if fold is not None:  # the drive's torques of the two explicit stages (Tm2 less its T2 term)
            tm1 = fold.motor1(step * dt, kicked)
            tm2 = fold.motor2_affine(tm1, kicked, (step + gamma) * dt)
        if step == 0:
            wbe = (wb - cg * (1.0 - R.mu2) * torque3) * inv2
        else:
            wbe = _sub(p2, _mul(slope2, w3))
            if not R.all_alive:
                wbe = np.where(R.alive, wbe, 0.0)
        _add(_mul(bq, q, base), _mul(bv, vp, tmp), base)
        _add(_mul(q, qq, q), _mul(qv, vp, tmp), q)  # qb
        _add(_dot(phi, base, alpha3), tops(t_new), alpha3)
        if fold is not None:
            _add(alpha3, fold.alpha3(tm1, tm2), alpha3)
        p3 = _mul(_add(_mul(k3, wb), alpha3), inv3)
        torque2, w2 = R.stage(wb, wbe, 2, hyst, fac2, hyst_plus, hyst_plus_nonzero)
        wb = _add(_mul(beta3, torque2), alpha3)
        wbe3 = _sub(p3, _mul(slope3, w2))
        if not R.all_alive:
            wbe3 = np.where(R.alive, wbe3, 0.0)
        _add(base, _mul(cv, torque2, tmp), vp)
        _add(q, _mul(cq, torque2, tmp), q)
        if fold is not None:
            fold.add_terms(vp, q, tm1, fold.motor2(tm2, torque2), tmp)
        _add(_dot(c12, state, alpha2), tops((step + 1 + gamma) * dt), alpha2)
        if fold is not None:
            if fold.pi:
                fold.end_sums(state, m)
            _add(alpha2, fold.alpha2(t_new), alpha2)
        torque3, w3 = R.stage(wb, wbe3, 3, hyst, fac3, hyst_plus, hyst_plus_nonzero)
        p2 = _mul(_add(_mul(k2, wb), alpha2), inv2)
        if R.any_static:
            R.stuck |= R.alive & R.static_lane & (np.abs(w3) < 1e-3)
        # end of step: divergence, output samples (linear in time), the step's values kept
        a_new = _mul(_sub(w3, w_old), inv_dt)
        bad = None
        if not np.maximum.reduce(_abs(w3, tmp1)) <= limit:  # also for NaN; then a_new is not finite either
            bad = _diverged(R, status, w3, a_new, limit)
        # the top torque: where this step or the next one holds an output sample
        wanted = k < n_out and k * out_dt <= (t_new + dt) * (1.0 + 1e-12)
        top_acc = top_bit * torque3 + _sum4(R.top_row * q) if wanted and drive != 1 else None
        speed_new = None
        if wanted and fold is not None:
            speed_new, motor = fold.top_outputs(t_new, torque3, top)
            if drive == 1:
                top_acc = motor
        if k < n_out and k * out_dt <= t_new * (1.0 + 1e-12):
            rows = slice(None) if R.all_alive else R.alive
            news = (w3, torque3, a_new, top_acc, speed_new)
            olds = (w_old, t_old, a_old, top_old, speed_old)
            while k < n_out and k * out_dt <= t_new * (1.0 + 1e-12):
                theta = (k * out_dt - step * dt) / dt
                for out, old, new in zip(outs, olds, news):
                    out[rows, k] = (old + theta * (new - old))[rows]
                k += 1
        if speed_new is not None:
            speed_old = speed_new
        w_old, t_old, a_old, top_old, a_hyst = _kept(
            R, (w3, torque3, a_new, top_acc, R.relax * a_new + R.keep_hyst * a_hyst),
            (w_old, t_old, a_old, top_old, a_hyst))
        if bad is not None:  # a diverged lane restarts from rest, its outputs no longer written
            torque3 = np.where(bad, 0.0, torque3)
            q[:, bad] = 0.0
            vp[:, bad] = 0.0
            _forget(R, bad)
        kicked = torque3


class _FloatFold:
    """_Fold's terms on floats for one realization: the same operations in the same order."""

    def __init__(self, fold, col):
        one = lambda x: float(np.asarray(x).reshape(-1)[0])  # noqa: E731
        R, self.fold, self.pi = fold.R, fold, fold.pi
        self.gdt, self.dr_pp = R.gdt, R.dr * one(fold.pp)
        self.pp, self.pp_d1, self.beta2, self.beta3 = map(one, (fold.pp, fold.pp_d1, fold.beta2, fold.beta3))
        self.psi_d1, self.psi_dr, self.psi_q = map(col, (fold.psi_d1, fold.psi_dr, fold.psi_q))
        if self.pi:
            self.t0, self.kp, self.ki, self.pk, self.psi_tk, self.gdt_pp2 = map(
                one, (fold.t0, R.kp, R.ki, fold.pk, fold.psi_tk, fold.gdt_pp2))
            self.c_v, self.c_tv, self.c_oq = map(col, (fold.c_v, fold.c_tv, fold.c_oq))
            self.sums = (0.0, 0.0, 0.0, 0.0)

    def alpha2(self, t, vp, q):
        """_Fold.end_sums and _Fold.alpha2."""
        if not self.pi:
            return self.pp * (self.gdt * -self.fold.R.top_acceleration_at(t))
        m = len(vp)
        self.sums = tuple(_sum_list([c[i] * x[i] for i in range(m)])
                          for c, x in ((self.c_v, vp), (self.c_v, q), (self.c_tv, vp), (self.c_oq, q)))
        s_vp, s_q = self.sums[:2]
        return (self.gdt * self.pp) * (self.t0 - (self.kp * s_vp + self.ki * s_q))

    def motors(self, t, t2, kicked):
        """_Fold.motor1 and _Fold.motor2_affine (t and t2 the stages' times)."""
        if not self.pi:
            R = self.fold.R
            return -R.top_acceleration_at(t), -R.top_acceleration_at(t2)
        s_vp, s_q, s_tvp, s_oq = self.sums
        tm1 = (self.t0 - self.kp * (s_vp - self.pk * kicked)) - self.ki * s_q
        s_v = s_vp - self.pk * kicked
        s_tv = s_tvp - self.psi_tk * kicked
        tm2 = (self.t0 - self.kp * ((s_v - s_tv - s_oq) + self.gdt_pp2 * tm1)) - self.ki * (s_q + self.gdt * s_v)
        return tm1, tm2

    def add_terms(self, vp, q, tm1, a2, torque2):
        """_Fold.motor2 and _Fold.add_terms."""
        m = len(vp)
        if self.pi:
            tm2 = a2 + self.kp * self.pk * torque2
            vp = [vp[i] + self.psi_d1[i] * tm1 for i in range(m)]
            vp = [vp[i] + self.psi_dr[i] * tm2 for i in range(m)]
        else:
            vp = [vp[i] + (self.psi_d1[i] * tm1 + self.psi_dr[i] * a2) for i in range(m)]
        return vp, [q[i] + self.psi_q[i] * tm1 for i in range(m)]

    def top_outputs(self, t, torque3, top):
        if not self.pi:
            return self.fold.R.top_at(t), None
        s_vp, s_q = self.sums[:2]
        s_v = s_vp - self.pk * torque3
        return top + s_v, (self.t0 - self.kp * s_v) - self.ki * s_q


def _sum4_list(x):
    """_sum4 over a list of floats: the same additions in the same order."""
    m = len(x)
    y = [x[j] if j < m else 0.0 for j in range(4)]
    for i in range(4, m, 4):
        for j in range(min(4, m - i)):
            y[j] = y[j] + x[i + j]
    return (y[0] + y[2]) + (y[1] + y[3])


def _tanh(x):
    return float(np.tanh(x))  # NumPy's tanh, as the array code: the same bits


def _solve_one(wbe, c, guess, a1, a2, a3):
    """_solve for one lane on floats (the same operations): the root and g'."""
    positive = wbe > 0.0
    lo = 0.0 if positive else wbe
    hi = wbe if positive else 0.0
    w = min(max(guess, lo), hi)
    if wbe == 0.0 or c == 0.0:
        return wbe, 1.0
    for _ in range(MAX_NEWTON + 1):
        x = a1 * w
        t = _tanh(x)
        a3ww = a3 * (w * w)
        inv_d = 1.0 / (1.0 + a3ww)
        ad = a2 * inv_d
        g = (w - wbe) + c * (t + ad * w)
        gp = 1.0 + c * (a1 * (1.0 - t * t) + ad * (1.0 - a3ww) * inv_d)
        newton = gp > 0.0
        if newton:
            slope, step = gp, g / gp
        else:
            slope, step = 1.0, 0.0
        wn = w - step
        tol = 1e-7 if abs(x) > SATURATED else 1e-11
        if abs(step) <= tol * (1.0 + abs(w)) and newton:
            return wn, slope
        if g > 0.0:
            hi = w
        else:
            lo = w
        mid = 0.5 * (lo + hi)
        w = wn if (lo < wn and wn < hi and newton) else mid
    return w, slope


def _integrate_one(a) -> None:
    """_integrate_decoupled for one realization, on Python floats: the same operations."""
    R = _Run(a)
    m, dt = R.m, R.dt
    n_steps, n_out, out_dt = int(a["n_steps"]), int(a["n_out"]), float(a["out_dt"])
    gamma, top, drive = float(a["gamma"]), float(a["top_speed"]), R.drive
    outs = [o[0] for o in (a["out_speed"], a["out_torque"], a["out_acc"], a["out_top"])
            + ((a["out_top_speed"],) if drive else ())]
    status = a["status"]
    one = lambda x: float(np.asarray(x).reshape(-1)[0])  # noqa: E731
    cg, inv_cg, beta2, beta3, top_bit = map(one, (R.cg, R.inv_cg, R.beta2, R.beta3, R.top_bit))
    col = lambda x: [float(v) for v in np.asarray(x)[:, 0]]  # noqa: E731
    kick, bq, bv, qq, qv = map(col, (R.kick, R.bq, R.bv, R.qq, R.qv))
    phi, cv, cq, c1, c2, top_row = map(col, (R.phi, R.cv, R.cq, R.c1, R.c2, R.top_row))
    a0, a1, a2, a3, g1, g2 = map(one, (R.a0, R.a1, R.a2, R.a3, R.g1, R.g2))
    mu2, mu3, inv2, inv3, visc = map(one, (R.mu2, R.mu3, R.inv2, R.inv3, R.visc))
    t_static, static_lane = one(R.t_static), bool(R.static_lane[0])
    scale_k = {2: one(R.scale_k[2]), 3: one(R.scale_k[3])}
    factor = [float(v) for v in R.factor[:, 0]]
    nf, factor_dt = len(factor), float(a["factor_dt"])

    def factor_at(t):
        if nf == 1:
            return None
        x = t / factor_dt
        j = int(x)
        if j >= nf - 1:
            return factor[nf - 1]
        return factor[j] + (x - j) * (factor[j + 1] - factor[j])

    top0 = R.top_at(0.0)
    f0 = _tanh(a1 * top0) + a2 * top0 / (1.0 + a3 * top0 * top0)
    t_old = a0 * factor[0] * f0 + visc * top0
    top_old = t_old if drive == 1 else top_bit * t_old
    w_old, a_old, speed_old = top0, 0.0, top0
    a_hyst, relax, keep_hyst = 0.0, one(R.relax), one(R.keep_hyst)
    for out, first in zip(outs, (w_old, t_old, a_old, top_old, speed_old)):
        out[0] = first
    q, vp = [0.0] * m, [0.0] * m
    torque3, w3, kicked = t_old, top0, 0.0
    fold = _FloatFold(_Fold(R, np.array([t_old])), col) if drive else None
    if fold is not None:
        beta2, beta3 = fold.beta2, fold.beta3
    tops = R.top_at if drive == 2 else (lambda t: top)
    k2 = (beta2 - cg * (1.0 - mu2)) * inv_cg
    k3 = (beta3 - cg * (1.0 - mu3)) * inv_cg
    slope2, slope3 = k2 * inv2, k3 * inv3
    state = {"w": top0, "wbe": top0, "c": None, "slope": 1.0, "stuck": False}
    limit = float(a["speed_limit"])
    hyst_on = g1 != 0.0

    def stage(wb, wbe, which, hyst, fac):
        scale = scale_k[which] if fac is None else scale_k[which] * fac
        if hyst is None:
            c = scale
        else:
            sign = 1.0 if wbe > 0.0 else (-1.0 if wbe < 0.0 else 0.0)
            c = scale * max(1.0 + sign * hyst, 0.0)
        hold = False
        if R.any_static:
            hold = state["stuck"] and abs(wb) <= cg * t_static
            state["stuck"] = hold
        last_w, last_c = state["w"], state["c"]
        g0 = last_w - wbe
        if last_c is not None:  # c f(last_w) as (c / c_last) (wbe_last - w_last), 0 where c_last = 0
            g0 = g0 + (c / last_c if last_c != 0.0 else 0.0) * (state["wbe"] - last_w)
        guess = last_w - g0 / state["slope"]
        w, state["slope"] = _solve_one(wbe, c, guess, a1, a2, a3)
        state["w"], state["wbe"], state["c"] = w, wbe, c
        torque = (wb - w) * inv_cg
        if hold:
            torque, w = wb * inv_cg, 0.0
        return torque, w

    k = 1
    alpha2 = p2 = 0.0
    for step in range(n_steps):
        hyst = g1 * _tanh(g2 * a_hyst) if hyst_on else None
        fac2 = factor_at((step + gamma) * dt)
        fac3 = factor_at((step + 1) * dt)
        t_new = (step + 1) * dt
        if step == 0:
            alpha2 = tops(gamma * dt) + _sum_list([c1[i] * vp[i] for i in range(m)]
                                                  + [c2[i] * q[i] for i in range(m)])
            if fold is not None:
                alpha2 = alpha2 + fold.alpha2(0.0, vp, q)
        v = [vp[i] - kick[i] * kicked for i in range(m)]
        wb = alpha2 + beta2 * kicked
        if fold is not None:
            tm1, tm2 = fold.motors(step * dt, (step + gamma) * dt, kicked)
        wbe = (wb - cg * (1.0 - mu2) * torque3) * inv2 if step == 0 else p2 - slope2 * w3
        base = [bq[i] * q[i] + bv[i] * v[i] for i in range(m)]
        qb = [qq[i] * q[i] + qv[i] * v[i] for i in range(m)]
        alpha3 = tops(t_new) + _sum_list([phi[i] * base[i] for i in range(m)])
        if fold is not None:
            alpha3 = alpha3 + (fold.pp_d1 * tm1 + fold.dr_pp * tm2)
        p3 = (alpha3 + k3 * wb) * inv3
        torque2, w2 = stage(wb, wbe, 2, hyst, fac2)
        wb = alpha3 + beta3 * torque2
        wbe3 = p3 - slope3 * w2
        vp = [base[i] + cv[i] * torque2 for i in range(m)]
        q = [qb[i] + cq[i] * torque2 for i in range(m)]
        if fold is not None:
            vp, q = fold.add_terms(vp, q, tm1, tm2, torque2)
        alpha2 = tops((step + 1 + gamma) * dt) + _sum_list([c1[i] * vp[i] for i in range(m)]
                                                      + [c2[i] * q[i] for i in range(m)])
        if fold is not None:
            alpha2 = alpha2 + fold.alpha2(t_new, vp, q)
        torque3, w3 = stage(wb, wbe3, 3, hyst, fac3)
        p2 = (alpha2 + k2 * wb) * inv2
        if R.any_static and static_lane and abs(w3) < 1e-3:
            state["stuck"] = True
        a_new = (w3 - w_old) * (1.0 / dt)
        if not (abs(w3) <= limit and abs(a_new) <= np.finfo(float).max):
            status[0] = 1  # diverged: nothing more of this realization is written
            break
        wanted = k < n_out and k * out_dt <= (t_new + dt) * (1.0 + 1e-12)
        top_acc = None
        if wanted and drive != 1:
            top_acc = top_bit * torque3 + _sum4_list([top_row[i] * q[i] for i in range(m)])
        speed_new = None
        if wanted and fold is not None:
            speed_new, motor = fold.top_outputs(t_new, torque3, top)
            if drive == 1:
                top_acc = motor
        while k < n_out and k * out_dt <= t_new * (1.0 + 1e-12):
            theta = (k * out_dt - step * dt) / dt
            for out, old, new in zip(outs, (w_old, t_old, a_old, top_old, speed_old),
                                     (w3, torque3, a_new, top_acc, speed_new)):
                out[k] = old + theta * (new - old)
            k += 1
        if speed_new is not None:
            speed_old = speed_new
        w_old, t_old, a_old, top_old = w3, torque3, a_new, top_acc
        a_hyst = relax * a_new + keep_hyst * a_hyst
        kicked = torque3
