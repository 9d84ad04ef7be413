"""An independent torsional drillstring simulator (numpy/scipy only, nothing from stickslip).

Written to test `stickslip` on records it did not make. Everything here differs on purpose
from the project's FEM + modal reduction + IMEX Runge-Kutta:

- **Discretization**: a lumped-mass chain. Each section is cut into equal segments (N in all,
  about 40-80, handed out in proportion to length with at least 2 a section); segment j is a
  torsional spring ``k_j = G Ip_j / h_j`` and its inertia ``rho Ip_j h_j`` is split half and
  half between its two end nodes. The top node turns at the top speed Omega (stiff drive);
  in the rotating frame ``theta = Omega t + u`` it is clamped, u = 0. No modal truncation:
  every one of the N degrees of freedom is integrated.
- **Damping**: Rayleigh damping on the rotating-frame velocities, ``C = alpha M + beta K``:
  alpha (a per-node viscous term) and beta (a stiffness-proportional, material term on the
  twist rate of every segment) are chosen so that mode 1 has ``xi1_alpha + xi1_beta`` (by
  default 0.004 + 0.003 = 0.7 %); higher modes get more and more damping from beta, unlike the
  project's flat modal ratios (0.005, 0.03, 0.03, 0.005, ...).
- **Bit law** (seed Eqs. 11-13) times a random torque factor:
  ``T = F(t) * a0 [tanh(a1 w) + a2 w / (1 + a3 w^2)] * max(0, 1 + sign(w) g1 tanh(g2 dw/dt))``
  with w the absolute bit speed. The factor's floor at 0 keeps the friction from driving the bit.
- **Torque factor** ``F(t) = exp(X(t) - s^2/2)``: X a stationary Gaussian process with a
  *Gaussian* correlation ``exp(-tau^2 / (2 l^2))`` (smooth, unlike an Ornstein-Uhlenbeck
  process), made by randomised spectral sampling: ``X = s sqrt(2/K) sum_k cos(w_k t + phi_k)``
  with ``w_k ~ N(0, 1/l^2)``, ``phi_k ~ U(0, 2 pi)``, K = 128. Its integral correlation time is
  ``l sqrt(pi/2)`` (``corr_time`` below is that integral time).
- **Time integration**: the full first-order system ``y' = A y + b T`` (y = [u, u']) is
  integrated with Alexander's two-stage, second-order, L-stable SDIRK method
  (gamma = 1 - 1/sqrt 2), implicit in *every* degree of freedom. Each stage solves
  ``(I - gamma dt A) Y = R + gamma dt b T``; with ``P = (I - gamma dt A)^-1`` precomputed,
  the stage state is affine in the unknown bit torque: ``Y = P R + gamma dt (P b) T``. So the
  bit speed ``v = v0 + q T`` and the bit acceleration (the stage derivative,
  ``a = (v - R_v) / (gamma dt) = a_0 + s T``) are both affine in T, and each stage is one
  scalar equation ``G(T) = T - T_law(v(T), a(T)) F = 0``.
- **The hysteresis's algebraic loop** is resolved *exactly* (no lag, no fixed-point
  iteration): the acceleration in the hysteretic factor is the stage's own implicit
  acceleration, which depends on the torque being solved for. Since ``q < 0`` and ``s < 0``
  (more bit torque, less bit speed and acceleration), ``T_law`` times the factor decreases in T
  wherever the law rises with speed, so G is increasing there and the root is unique; G is
  solved by Newton's method safeguarded by a bracket ``|T| <= a0 (1 + a2 / (2 sqrt a3)) (1 +
  g1) max F`` and bisection.
- **Output**: sampled at ``rate`` Hz (100 by default) by taking every (1 / (rate dt))-th step,
  with white Gaussian sensor noise added: ``speed_noise`` rad/s on the bit speed and
  ``torque_noise`` (a fraction of the mean bit torque) on the torque.

Run ``python simulator.py --verify`` for the checks (lumped chain's first frequency against the
continuous bar, an energy balance, convergence on halving dt).
"""
from __future__ import annotations

import argparse
import math
import sys
import time as _time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.optimize as sopt

GAMMA = 1.0 - 1.0 / math.sqrt(2.0)


@dataclass(frozen=True)
class Well:
    """A vertical string: sections (name, length m, OD m, ID m) top to bottom."""

    name: str
    sections: tuple
    top_speed: float                 # rad/s
    density: float = 7800.0          # kg/m^3
    shear_modulus: float = 80.0e9    # Pa

    def polar(self, od, idi):
        return math.pi / 32.0 * (od ** 4 - idi ** 4)


@dataclass(frozen=True)
class Law:
    a0: float
    a1: float
    a2: float
    a3: float
    g1: float = 0.0
    g2: float = 0.0


@dataclass
class Chain:
    """The lumped-mass chain of a well: masses M (kg m^2), springs k (N m/rad), A, b."""

    well: Well
    segments: int = 60
    xi_alpha: float = 0.004
    xi_beta: float = 0.003
    M: np.ndarray = field(init=False)
    K: np.ndarray = field(init=False)
    C: np.ndarray = field(init=False)
    omega1: float = field(init=False)

    def __post_init__(self):
        w = self.well
        L = np.array([s[1] for s in w.sections])
        n_sec = np.maximum(2, np.round(self.segments * L / L.sum()).astype(int))
        ks, ms, hs = [], [], []
        for (name, length, od, idi), n in zip(w.sections, n_sec):
            ip = w.polar(od, idi)
            h = length / n
            ks += [w.shear_modulus * ip / h] * n
            ms += [w.density * ip * h] * n
            hs += [h] * n
        self.k = np.array(ks)
        self.m_seg = np.array(ms)
        self.h = np.array(hs)
        n = len(ks)
        self.n = n
        # free nodes 1..n (node 0 is the top, clamped in the rotating frame)
        mass = np.zeros(n)
        mass += 0.5 * self.m_seg                       # lower half of segment j -> node j
        mass[:-1] += 0.5 * self.m_seg[1:]              # upper half of segment j+1 -> node j
        self.mass = mass
        K = np.zeros((n, n))
        for j in range(n):                             # segment j joins node j-1 (or top) and j
            K[j, j] += self.k[j]
            if j > 0:
                K[j - 1, j - 1] += self.k[j]
                K[j - 1, j] -= self.k[j]
                K[j, j - 1] -= self.k[j]
        self.K = K
        self.M = np.diag(mass)
        lam = sla.eigh(K, self.M, eigvals_only=True)
        self.omegas = np.sqrt(lam)
        self.omega1 = self.omegas[0]
        alpha = 2.0 * self.xi_alpha * self.omega1
        beta = 2.0 * self.xi_beta / self.omega1
        self.alpha, self.beta = alpha, beta
        self.C = alpha * self.M + beta * K
        minv = 1.0 / mass
        self.A = np.block([[np.zeros((n, n)), np.eye(n)],
                           [-minv[:, None] * K, -minv[:, None] * self.C]])
        self.b = np.zeros(2 * n)
        self.b[-1] = -minv[-1]                         # bit torque opposes the bit node

    def damping_ratios(self):
        return self.alpha / (2 * self.omegas) + self.beta * self.omegas / 2


def continuous_frequencies(well: Well, n: int = 3):
    """First n natural frequencies (rad/s) of the continuous multi-section bar, fixed top and
    free bit, by exact transfer matrices (root of the bit torque for a unit top moment)."""
    c = math.sqrt(well.shear_modulus / well.density)

    def bit_torque(om):
        th, tq = 0.0, 1.0                              # state at the top: twist 0, torque 1
        for _, length, od, idi in well.sections:
            z = well.shear_modulus * well.polar(od, idi) * om / c   # G Ip k
            kl = om / c * length
            th, tq = (th * math.cos(kl) + tq * math.sin(kl) / z,
                      -th * z * math.sin(kl) + tq * math.cos(kl))
        return tq

    roots, grid = [], np.linspace(1e-4, 200.0, 200001)
    vals = np.array([bit_torque(g) for g in grid[::50]])
    g = grid[::50]
    for i in range(len(g) - 1):
        if vals[i] * vals[i + 1] < 0:
            roots.append(sopt.brentq(bit_torque, g[i], g[i + 1]))
            if len(roots) == n:
                break
    return np.array(roots)


def torque_factor_paths(times_list, std, corr_time, rng, components=128):
    """F(t) = exp(X - std^2/2) at each array of times; X Gaussian, correlation exp(-t^2/2l^2),
    l = corr_time / sqrt(pi/2) (corr_time the integral correlation time)."""
    ell = corr_time / math.sqrt(math.pi / 2.0)
    w = rng.normal(0.0, 1.0 / ell, components)
    phi = rng.uniform(0.0, 2 * math.pi, components)
    amp = std * math.sqrt(2.0 / components)
    out = []
    for t in times_list:
        x = np.empty_like(t)
        for i in range(0, len(t), 20000):
            tt = t[i:i + 20000]
            x[i:i + 20000] = amp * np.cos(np.outer(tt, w) + phi).sum(axis=1)
        out.append(np.exp(x - 0.5 * std ** 2))
    return out


def law_torque(w, a, law: Law):
    base = law.a0 * (math.tanh(law.a1 * w) + law.a2 * w / (1.0 + law.a3 * w * w))
    if law.g1 == 0.0:
        return base, law.a0 * (law.a1 / math.cosh(law.a1 * w) ** 2
                               + law.a2 * (1 - law.a3 * w * w) / (1 + law.a3 * w * w) ** 2), 0.0
    sg = 1.0 if w > 0 else (-1.0 if w < 0 else 0.0)
    th = math.tanh(law.g2 * a)
    fac = 1.0 + sg * law.g1 * th
    dbase = law.a0 * (law.a1 / math.cosh(min(law.a1 * abs(w), 350.0)) ** 2
                      + law.a2 * (1 - law.a3 * w * w) / (1 + law.a3 * w * w) ** 2)
    if fac <= 0.0:
        return 0.0, 0.0, 0.0
    dfac = sg * law.g1 * law.g2 * (1.0 - th * th)
    return base * fac, dbase * fac, base * dfac       # T, dT/dw, dT/da


def solve_stage(v0, q, a0_, s, omega, law, f, tmax, t_guess):
    """Root of G(T) = T - f * T_law(omega + v0 + q T, a0_ + s T); safeguarded Newton."""
    lo, hi = -tmax, tmax
    t = min(max(t_guess, lo), hi)
    for _ in range(60):
        w = omega + v0 + q * t
        a = a0_ + s * t
        tl, dw, da = law_torque(w, a, law)
        g = t - f * tl
        if g > 0:
            hi = t
        else:
            lo = t
        if abs(g) < 1e-9 * (abs(t) + 1.0):
            return t, w, a
        dg = 1.0 - f * (dw * q + da * s)
        tn = t - g / dg if dg > 0 else 0.5 * (lo + hi)
        if not (lo < tn < hi):
            tn = 0.5 * (lo + hi)
        if hi - lo < 1e-10 * (abs(t) + 1.0):
            t = tn
            break
        t = tn
    w = omega + v0 + q * t
    return t, w, a0_ + s * t


def simulate(well: Well, law: Law, duration, dt=1.0e-3, rate=100.0, segments=60,
             fluct_std=0.0, fluct_time=1.0, rng=None, transient=20.0, xi_alpha=0.004,
             xi_beta=0.003, energy=False):
    """Integrate the chain; return dict of noise-free arrays at ``rate`` Hz after ``transient``.

    Returns time, bit_speed (absolute, rad/s), bit_torque (N m), top_torque (N m) and, when
    ``energy``, the energy-balance residual terms.
    """
    rng = np.random.default_rng(rng)
    ch = Chain(well, segments=segments, xi_alpha=xi_alpha, xi_beta=xi_beta)
    n = ch.n
    every = int(round(1.0 / (rate * dt)))
    if abs(every * rate * dt - 1.0) > 1e-9:
        raise ValueError(f"dt must divide 1/rate, got dt={dt}, rate={rate}")
    steps = int(round((duration + transient) / dt))
    gdt = GAMMA * dt
    P = np.linalg.inv(np.eye(2 * n) - gdt * ch.A)
    w_ = P @ ch.b
    iv = 2 * n - 1                                   # index of the bit's velocity
    q = gdt * w_[iv]
    s = w_[iv]
    omega = well.top_speed
    tb = np.arange(steps) * dt
    if fluct_std > 0:
        f1, f2 = torque_factor_paths([tb + gdt, tb + dt], fluct_std, fluct_time, rng)
        fmax = max(f1.max(), f2.max())
    else:
        f1 = f2 = np.ones(steps)
        fmax = 1.0
    tmax = law.a0 * (1.0 + abs(law.a2) / (2.0 * math.sqrt(law.a3))) * (1.0 + law.g1) * fmax * 1.01
    # start-up from rest: the string untwisted and still (u' = -Omega in the rotating frame)
    # while the top turns at Omega from t = 0
    y = np.concatenate([np.zeros(n), -omega * np.ones(n)])
    T = 0.0
    n_out = steps // every + 1
    out_v = np.empty(n_out)
    out_t = np.empty(n_out)
    out_top = np.empty(n_out)
    out_T_arr = np.empty(n_out)
    k_out = 0
    E_terms = []
    if energy:
        def E(yy):
            u, v = yy[:n], yy[n:]
            return 0.5 * v @ (ch.mass * v) + 0.5 * u @ ch.K @ u
        def pdiss(yy, tq):
            v = yy[n:]
            return v @ ch.C @ v + v[-1] * tq
        e0 = E(y)
        diss = 0.0
        p_prev = pdiss(y, T)
    for i in range(steps):
        if i % every == 0:
            out_t[k_out] = tb[i]
            out_v[k_out] = omega + y[iv]
            out_top[k_out] = ch.k[0] * (-y[0])        # top spring's torque (rotating frame)
            out_T_arr[k_out] = T
            k_out += 1
        # stage 1
        R1 = y
        Y0 = P @ R1
        T1, _, _ = solve_stage(Y0[iv], q, (Y0[iv] - R1[iv]) / gdt, s, omega, law, f1[i], tmax, T)
        Y1 = Y0 + gdt * w_ * T1
        K1 = (Y1 - y) / gdt
        # stage 2
        R2 = y + (1 - GAMMA) * dt * K1
        Y0 = P @ R2
        T2, _, _ = solve_stage(Y0[iv], q, (Y0[iv] - R2[iv]) / gdt, s, omega, law, f2[i], tmax, T1)
        y_new = Y0 + gdt * w_ * T2
        if energy:
            # dissipated power integrated with the method's own weights (1-gamma, gamma)
            p1 = pdiss(Y1, T1)
            p2 = pdiss(y_new, T2)
            diss += dt * ((1 - GAMMA) * p1 + GAMMA * p2)
        y = y_new
        T = T2
    res = {"time": out_t[:k_out], "bit_speed": out_v[:k_out], "bit_torque": out_T_arr[:k_out],
           "top_torque": out_top[:k_out], "chain": ch}
    keep = res["time"] >= transient - 1e-12
    for key in ("time", "bit_speed", "bit_torque", "top_torque"):
        res[key] = res[key][keep]
    res["time"] = res["time"] - res["time"][0]
    if energy:
        res["energy"] = {"E0": e0, "E1": E(y), "dissipated": diss}
    return res


def add_noise(res, speed_noise, torque_noise_frac, rng):
    rng = np.random.default_rng(rng)
    v = res["bit_speed"] + rng.normal(0, speed_noise, res["bit_speed"].shape)
    sig_t = torque_noise_frac * float(np.mean(res["bit_torque"]))
    t = res["bit_torque"] + rng.normal(0, sig_t, res["bit_torque"].shape)
    return v, t, sig_t


def write_csv(path, time, speed, torque, top_speed=None):
    cols = [time, speed, torque]
    header = "time,bit_speed,bit_torque"
    if top_speed is not None:
        cols.append(top_speed)
        header += ",top_speed"
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=header, comments="",
               fmt="%.6f")


def stick_slip_stats(time, speed, omega):
    """Cycles by a Schmitt trigger of this file's own (stick < 0.1 Omega, slip > 0.5 Omega)."""
    state, starts = "slip", []
    for i, v in enumerate(speed):
        if state == "slip" and v < 0.1 * omega:
            state = "stick"
        elif state == "stick" and v > 0.5 * omega:
            state = "slip"
            starts.append(time[i])
    per = np.diff(starts)
    return {"cycles": max(len(starts) - 1, 0),
            "period_median": float(np.median(per)) if len(per) else float("nan"),
            "stick_fraction": float(np.mean(speed < 0.1 * omega)),
            "peak_over_omega": float(np.percentile(speed, 99.5) / omega)}


# ----------------------------------------------------------------------------- verification
def verify(out=sys.stdout):
    from wells import WELLS, TRUTH_BASE
    p = lambda *a: print(*a, file=out, flush=True)
    p("== independent simulator: verification ==")
    # 1. uniform bar: lumped chain against omega_n = (2n-1) pi c / (2 L)
    bar = Well("uniform bar", (("pipe", 3000.0, 0.140, 0.1214),), top_speed=10.0)
    c = math.sqrt(bar.shear_modulus / bar.density)
    for nseg in (20, 40, 60, 80):
        ch = Chain(bar, segments=nseg)
        f_num = ch.omegas[:3] / (2 * math.pi)
        f_an = np.array([(2 * k - 1) * math.pi * c / (2 * 3000.0) for k in (1, 2, 3)]) / (2 * math.pi)
        p(f"uniform 3000 m bar, N={nseg:2d}: f1..3 chain {np.round(f_num, 5)} Hz, "
          f"analytic {np.round(f_an, 5)} Hz, rel. error {np.round(f_num / f_an - 1, 6)}")
    # 2. each well: chain against the exact multi-section transfer-matrix frequencies
    for key, well in WELLS.items():
        fa = continuous_frequencies(well, 3) / (2 * math.pi)
        for nseg in (40, 60, 80):
            ch = Chain(well, segments=nseg)
            fn = ch.omegas[:3] / (2 * math.pi)
            p(f"well {key}, N={ch.n:2d}: f1..3 chain {np.round(fn, 5)} Hz, exact {np.round(fa, 5)} Hz,"
              f" rel. err {np.round(fn / fa - 1, 5)}; damping ratios 1..4 {np.round(ch.damping_ratios()[:4], 4)}")
    # 3. energy balance over a stick-slip run
    key = "w3km"
    truth = TRUTH_BASE[key]
    t0 = _time.time()
    r = simulate(WELLS[key], truth, 40.0, dt=1e-3, transient=0.0, energy=True,
                 fluct_std=0.07, fluct_time=1.0, rng=1)
    e = r["energy"]
    # energy in the rotating frame: E1 - E0 + dissipated (damping + bit power on u') = 0
    # (the top's work in the absolute frame is Omega * int T_top, here absorbed in u's frame)
    resid = e["E1"] - e["E0"] + e["dissipated"]
    p(f"energy balance, well {key}, 40 s stick-slip with fluctuation (rotating frame, dt 1 ms): "
      f"E0 {e['E0']:.1f} J, E1 {e['E1']:.1f} J, int(u'Cu' + u'_bit T) dt {e['dissipated']:.1f} J, "
      f"residual {resid:.3g} J = {resid / max(abs(e['E0']), abs(e['dissipated'])):.2e} of the "
      f"largest term ({_time.time() - t0:.1f} s)")
    # 4. convergence on halving dt (no fluctuation, hysteretic law)
    for key in WELLS:
        runs = {}
        for dt in (2e-3, 1e-3, 5e-4, 2.5e-4):
            rr = simulate(WELLS[key], TRUTH_BASE[key], 40.0, dt=dt, rate=100.0, transient=0.0)
            runs[dt] = rr
        ref = runs[2.5e-4]
        for dt in (2e-3, 1e-3, 5e-4):
            d = runs[dt]
            m = min(len(d["bit_speed"]), len(ref["bit_speed"]))
            win = d["time"][:m] <= 20.0
            dv = np.max(np.abs(d["bit_speed"][:m][win] - ref["bit_speed"][:m][win]))
            dT = np.max(np.abs(d["bit_torque"][:m][win] - ref["bit_torque"][:m][win]))
            st = stick_slip_stats(d["time"], d["bit_speed"], WELLS[key].top_speed)
            p(f"well {key} dt={dt * 1e3:.2f} ms vs 0.25 ms: max |dv| {dv:.4f} rad/s, max |dT| "
              f"{dT:.1f} N m over the first 20 s; period {st['period_median']:.4f} s, peak/Omega "
              f"{st['peak_over_omega']:.4f}, stick fraction {st['stick_fraction']:.4f}")
        st = stick_slip_stats(ref["time"], ref["bit_speed"], WELLS[key].top_speed)
        p(f"well {key} dt=0.25 ms: period {st['period_median']:.4f} s, peak/Omega "
          f"{st['peak_over_omega']:.4f}, stick fraction {st['stick_fraction']:.4f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--verify", action="store_true")
    args = ap.parse_args()
    if args.verify:
        verify()
