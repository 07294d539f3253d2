"""The fan gain g_max of a TCA from forced-convection correlations (docs/fans.md).

Prints, for coil diameters and air speeds, the Churchill-Bernstein Nusselt number of a
cylinder in cross-flow, the mixed-convection film coefficient with the still air's natural
convection (Churchill's cube combination), and the gain ``g = lambda_fan / lambda_0 - 1``
of a TCA whose still-air conductance is the paper's (0.0235 W/K over pi d L, L = 100 mm):

    lambda_0 / A = h_nat + h_rad + h_cond,
    lambda_fan / A = f (h_mix + h_rad) + (1 - f) (h_nat + h_rad) + h_cond,

``h_cond`` the clamps' share that air does not change (what the paper's lambda_0 has beyond
natural convection and radiation), ``f`` the fraction of the coil's surface in the
cross-flow (a coil shields its inner turns). Air at a film temperature of 60 °C, the TCA at
95 °C in 25 °C ambient, emissivity 0.9. Usage::

    python scripts/fan_gain_estimate.py [--exposed 0.6]
"""

from __future__ import annotations

import argparse
import math

NU = 1.9e-5  # kinematic viscosity of air at 60 °C (m^2/s)
K_AIR = 0.0287  # conductivity (W/(m K))
PR = 0.71
ALPHA = NU / PR  # thermal diffusivity (m^2/s)
T_S, T_A = 95.0 + 273.15, 25.0 + 273.15
LAMBDA_0, LENGTH = 0.0235, 0.100  # the paper's conductance (W/K) and TCA length (m)
EPS, SIGMA = 0.9, 5.670e-8


def churchill_bernstein(re: float) -> float:
    """Nu of a cylinder in cross-flow (Churchill and Bernstein 1977), all Re Pr > 0.2."""
    return 0.3 + (0.62 * re ** 0.5 * PR ** (1 / 3) / (1 + (0.4 / PR) ** (2 / 3)) ** 0.25
                  * (1 + (re / 282000) ** (5 / 8)) ** 0.8)


def morgan(d: float) -> float:
    """Nu of natural convection from a horizontal cylinder (Morgan 1975, 1e-2 < Ra < 1e2)."""
    ra = 9.81 / (0.5 * (T_S + T_A)) * (T_S - T_A) * d ** 3 / (NU * ALPHA)
    return 1.02 * ra ** 0.148


def gain(d: float, speed: float, exposed: float) -> dict[str, float]:
    """Film coefficients (W/(m^2 K)) and the gain of one coil diameter and air speed."""
    area = math.pi * d * LENGTH
    h_rad = EPS * SIGMA * (T_S ** 4 - T_A ** 4) / (T_S - T_A)
    nu_n = morgan(d)
    h_nat = nu_n * K_AIR / d
    h_cond = max(LAMBDA_0 / area - h_nat - h_rad, 0.0)
    re = speed * d / NU
    nu_f = churchill_bernstein(re)
    nu_mix = (nu_f ** 3 + nu_n ** 3) ** (1 / 3)
    h_mix = nu_mix * K_AIR / d
    lam0 = h_nat + h_rad + h_cond
    lamf = exposed * (h_mix + h_rad) + (1 - exposed) * (h_nat + h_rad) + h_cond
    return {"Re": re, "Nu_forced": nu_f, "h_nat": h_nat, "h_rad": h_rad, "h_cond": h_cond,
            "h_mix": h_mix, "g": lamf / lam0 - 1.0}


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--exposed", type=float, default=0.6,
                    help="fraction of the coil surface in the cross-flow")
    a = ap.parse_args()
    print(f"fraction of the surface in the cross-flow: {a.exposed:g}")
    print("| coil mm | air m/s | Re | Nu (C-B) | h_mix W/m2K | h_nat | h_rad | h_cond | g |")
    print("|---|---|---|---|---|---|---|---|---|")
    for d_mm in (1.0, 1.5, 2.0):
        for v in (0.15, 1.0, 2.0, 3.0, 4.0, 5.0):
            r = gain(d_mm * 1e-3, v, a.exposed)
            print(f"| {d_mm:g} | {v:g} | {r['Re']:.0f} | {r['Nu_forced']:.2f} | "
                  f"{r['h_mix']:.0f} | {r['h_nat']:.0f} | {r['h_rad']:.1f} | "
                  f"{r['h_cond']:.0f} | {r['g']:.2f} |")
    # a neighbour TCA in the edge of another TCA's jet: a twentieth of the air speed
    own, side = gain(1.5e-3, 3.0, a.exposed)["g"], gain(1.5e-3, 0.15, a.exposed)["g"]
    print(f"1.5 mm coil: g at 3 m/s = {own:.2f}; at 0.15 m/s (5 % of it) = {side:.3f} "
          f"({side / own:.3f} of the gain; the s^0.5 law of the air speed would give "
          f"{0.05 ** 0.5:.3f})")


if __name__ == "__main__":
    main()
