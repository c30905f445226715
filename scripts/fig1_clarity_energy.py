"""Fig. 1 of the paper: clarity gained while hovering for T seconds against the energy spent.

A quadrotor flies to a target (energy p0), hovers T seconds measuring (power p1), flies back; clarity
follows eq. clarity_dynamics from q0 = 0 with C = 1, R = 20, Q = 0.001. Prints q_inf, the hover time T*
that maximises clarity / energy (clarity_gym.clarity.optimal_dwell_time), and the relative clarity
gains over T in [10, 20] s and [160, 320] s (paper: T* = 57.4 s, +49.7 %, +2.6 %), and writes the figure.

    python scripts/fig1_clarity_energy.py [--out outputs/fig1_clarity_energy.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from clarity_gym.clarity import clarity_step, information_rate, optimal_dwell_time, steady_state_clarity

C, R, Q, Q0 = 1.0, 20.0, 0.001, 0.0
P0_KJ, P1_KW = 36.0, 0.2  # energy to fly out and back; hover power


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/fig1_clarity_energy.png"))
    ap.add_argument("--t-max", type=float, default=400.0)
    args = ap.parse_args(argv)

    gamma = information_rate(C, R)
    q_inf = float(steady_state_clarity(gamma, Q))
    T = np.linspace(0.0, args.t_max, 400_001)
    q = clarity_step(Q0, gamma, Q, T)
    E = P0_KJ + P1_KW * T
    t_star = optimal_dwell_time(Q0, gamma, Q, P0_KJ, P1_KW, t_max=args.t_max)
    q_star, e_star = float(clarity_step(Q0, gamma, Q, t_star)), P0_KJ + P1_KW * t_star

    def qT(t):
        return float(clarity_step(Q0, gamma, Q, t))

    gain_early = (qT(20) - qT(10)) / qT(10)
    gain_late = (qT(320) - qT(160)) / qT(160)
    print(f"q_inf                          {q_inf:.5f}")
    print(f"T* (max clarity / energy)      {t_star:.2f} s   (paper: 57.4 s)   q(T*) = {q_star:.4f}, E(T*) = {e_star:.2f} kJ")
    print(f"clarity gain T = 10 -> 20 s    {100 * gain_early:.1f} %  (paper: 49.7 %)")
    print(f"clarity gain T = 160 -> 320 s  {100 * gain_late:.1f} %  (paper: 2.6 %)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(E, q, label="q(T)")
    ax.axhline(q_inf, color="r", ls="--", label=r"$q_\infty$")
    ax.plot(E, q_star / e_star * E, color="g", ls="--", label=f"max q/E at T* = {t_star:.1f} s")
    for t in (10, 20, 30, 40, 160, 320):
        ax.annotate(f"{t}s", (P0_KJ + P1_KW * t, qT(t)), fontsize=7)
    ax.set_xlim(P0_KJ, E[-1])
    ax.set_ylim(0, 1)
    ax.set_xlabel("energy E(T) = p0 + p1 T  [kJ]")
    ax.set_ylabel("clarity q(T)")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return {"q_inf": q_inf, "t_star": t_star, "gain_10_20": gain_early, "gain_160_320": gain_late}


if __name__ == "__main__":
    main()
