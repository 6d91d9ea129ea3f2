"""Loop analysis of the actuator force loops (docs/controller.md, "Inner force loop").

Two loops, one corner, linearised about PL = 0 (valve flow gain Kq = gamma sqrt(Psup)):

* legacy: the FOPID on e = (Fd - F) / Fref straight onto the valve. Plant u -> F is the valve lag,
  the flow integrator and the oil column against the quarter-car load (body Ms/4, wheel mu,
  spring, damper, tyre): F' = Ap Kq xv - sigma Ap^2 dv - beta F, dv = s X(s) F.
* new: load-flow inversion (the dv term cancelled, so the load drops out), lag inversion + spool
  loop, pressure feedback kF (+ FOPID trim Kp adds to kF). Exact discrete model of the 1 kHz
  sample: the valve lag integrated over the held interval (ZOH), the spool sensor read at k.

Run: python scripts/inner_loop_analysis.py  (numpy only; prints crossover, phase margin, and the
residual impedance a feedforward error eps leaves: eps sigma Ap^2 s / (s + kF)).
"""

from __future__ import annotations

import math

import numpy as np

H = 1e-3
AP, SIGMA, GAMMA, PSUP, KC, TAU, BETA = 3.35e-4, 4.515e13, 1.545e9, 10342500.0, 1e-3, 1 / 30, 1.0
KQ = GAMMA * math.sqrt(PSUP)
K_OIL = SIGMA * AP**2
FREF = AP * PSUP
MB, MW, KS, CS, KT = 1460.0 / 4, 40.0, 19960.0, 1290.0, 175500.0


def margins(w, L):
    """(crossover rad/s, phase margin deg, gain margin dB) of the open loop L(jw) on the grid w."""
    mag = np.abs(L)
    i = np.where((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    wc = pm = float("nan")
    if i.size:
        k = i[0]
        wc = w[k]
        pm = 180.0 + math.degrees(np.unwrap(np.angle(L))[k])
    ph = np.unwrap(np.angle(L))
    j = np.where((ph[:-1] > -math.pi) & (ph[1:] <= -math.pi))[0]
    gm = -20 * math.log10(mag[j[0]]) if j.size else float("inf")
    return wc, pm, gm


def relative_compliance(s):
    """X(s) = (Zb - Zw) / F for an equal and opposite force pair F on body and wheel."""
    zb_num = 1.0 / (MB * s**2)  # per unit net force on the body
    # solve [MB s^2 + k, -k; -k, MW s^2 + k + KT] [zb; zw] = [F; -F], k = KS + CS s
    k = KS + CS * s
    a11, a12, a21, a22 = MB * s**2 + k, -k, -k, MW * s**2 + k + KT
    det = a11 * a22 - a12 * a21
    zb = (a22 * 1.0 - a12 * -1.0) / det
    zw = (-a21 * 1.0 + a11 * -1.0) / det
    del zb_num
    return zb - zw


def legacy_loop(w, kp, ki, kd, lam, eta):
    s = 1j * w
    z1 = np.exp(-s * H)
    plant = AP * KQ * KC / (TAU * s + 1.0) / (s + BETA + K_OIL * s * relative_compliance(s))
    d = (1.0 - z1) / H  # GL operator's symbol
    c = (kp + ki * d ** (-lam) + kd * d**eta) / FREF
    zoh = (1.0 - z1) / (s * H)
    return c * plant * z1 * zoh  # sensor at k, command held: one sample of transport + ZOH


def new_loop(w, kf, ks, lead):
    """Open loop at the force measurement (nominal model, dv cancelled), exact discrete."""
    a = math.exp(-H / TAU)
    b_int = TAU * (1.0 - a)  # integral of the lag's free response over h
    z = np.exp(1j * w * H)
    # per unit measured force v: xv_ref = -kF v / (Ap Kq)
    g = -kf / (AP * KQ)
    c1 = 1.0 + lead * TAU / H  # on xv_ref[k]
    c0 = ks - lead * TAU / H  # on xv_ref[k-1]
    # u Kc = c1 xr + c0 xr z^-1 - ks xv ; xv z = a xv + (1 - a) u Kc ; F z = F + Ap Kq (b_int xv + (h - b_int) u Kc)
    xr = g  # per unit v
    m = c1 * xr + c0 * xr / z  # Kc u without the spool feedback
    # xv (z - a) = (1 - a)(m - ks xv)  ->  xv = (1 - a) m / (z - a + (1 - a) ks)
    xv = (1.0 - a) * m / (z - a + (1.0 - a) * ks)
    ukc = m - ks * xv
    f = AP * KQ * (b_int * xv + (H - b_int) * ukc) / (z - 1.0)
    return -f  # loop gain L = -F / v


def tracking(w, kf, ks, lead, pred=1.0):
    """Closed loop F / Fd of the new loop: demand rate + kF on the predicted demand, fd_p = fd (1 + P (1 - z^-1))."""
    z = np.exp(1j * w * H)
    g = -new_loop(w, 1.0, ks, lead)  # F per unit of (kF v) with kF = 1: the path r Ap -> F, negated
    g = -g
    fdp = 1.0 + pred * (1.0 - 1.0 / z)
    return g * ((1.0 - 1.0 / z) / H + kf) * fdp / (1.0 + kf * g)


def main() -> None:
    w = np.logspace(0, math.log10(math.pi / H) - 1e-3, 4000)
    print(f"oil column sigma Ap^2 = {K_OIL / 1e6:.2f} MN/m; valve corner 1/tau = {1 / TAU:.0f} rad/s")
    print("legacy FOPID straight onto the valve (crossover rad/s, PM deg, GM dB):")
    for name, g in {
        "tuned FL (Kp 13.4, Ki 17.9, Kd 1.0)": (13.435, 17.85, 1.0, 0.105, 0.515),
        "tuned FR (Kp 1.0, Ki 11.6, Kd 11.8)": (1.0, 11.56, 11.8, 0.748, 0.145),
        "Kp 1, Ki 1, Kd 1 (paper's lower bounds)": (1.0, 1.0, 1.0, 0.5, 0.5),
        "Kp 3, Ki 0, Kd 0": (3.0, 0.0, 0.0, 0.5, 0.5),
    }.items():
        wc, pm, gm = margins(w, legacy_loop(w, *g))
        print(f"  {name:44s} wc {wc:8.1f}  PM {pm:6.1f}  GM {gm:6.1f}")
    for kp in (0.1, 0.2, 0.3, 0.5, 1.0):
        wc, pm, gm = margins(w, legacy_loop(w, kp, 0.0, 0.0, 0.5, 0.5))
        print(f"  legacy P only, Kp {kp:4.1f}: wc {wc:7.1f}  PM {pm:6.1f}  GM {gm:6.1f} dB (oil-column peak near 60 Hz)")
    for kd in (0.01, 0.05, 0.1):
        wc, pm, gm = margins(w, legacy_loop(w, 0.2, 0.0, kd, 0.5, 1.0))
        print(f"  legacy Kp 0.2 + Kd {kd} (eta 1): wc {wc:7.1f}  PM {pm:6.1f}  GM {gm:6.1f} dB")
    print("new loop (inversion + spool loop + kF):")
    for kf, ks, lead in ((100, 15, 1), (300, 15, 1), (600, 15, 1), (850, 15, 1), (900, 15, 1), (1200, 15, 1), (600, 0, 1), (600, 15, 0)):
        wc, pm, gm = margins(w, new_loop(w, kf, ks, lead))
        print(f"  kF {kf:4d} ks {ks:3d} lead {lead}: wc {wc:7.1f} rad/s ({wc / 2 / math.pi:5.1f} Hz)  PM {pm:6.1f}  GM {gm:6.1f} dB"
              f"  residual damping of a 10 % flow error {0.1 * K_OIL / kf:7.0f} N s/m")
    print("new loop, tracking F / Fd (nominal, gain and lag in deg):")
    for kf, ks, lead in ((600, 15, 1), (600, 15, 0)):
        fs = np.array([1.0, 5.0, 10.0, 20.0, 40.0, 80.0])
        t = tracking(2 * np.pi * fs, kf, ks, lead)
        cells = "  ".join(f"{f:g} Hz {abs(x):.3f}/{-math.degrees(np.angle(x)):.1f}" for f, x in zip(fs, t))
        print(f"  kF {kf} ks {ks} lead {lead}: {cells}")


if __name__ == "__main__":
    main()
