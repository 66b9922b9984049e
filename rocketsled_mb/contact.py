"""The slipper-rail contact law (Adams IMPACT + Adams friction), as readable numpy.

The law runs natively in the plugin `rocketsled.sled` (csrc/sled.c); this module is its reference:
the public functions below are the test oracle, and `SLIDER_FIELDS` / `GLOBAL_FIELDS` name the
plugin's per-step outputs (its plugin state). SI units throughout.
"""
from __future__ import annotations

import numpy as np

# per-slipper outputs in the plugin state, in order (SLIDER_OUT = 20 in sled.c)
SLIDER_FIELDS = (
    ("normal_top", "N"), ("normal_hook", "N"), ("normal_side", "N"), ("friction", "N"), ("guide_lateral", "N"),
    ("spring", "N"), ("penetration", "m"), ("gap_top", "m"), ("gap_hook", "m"), ("gap_side", "m"),
    ("state", "-"), ("top_rear", "N"), ("top_front", "N"), ("hook_rear", "N"), ("hook_front", "N"),
    ("side_rear", "N"), ("side_front", "N"), ("roll", "rad"), ("yaw", "rad"), ("substeps", "-"),
)
GLOBAL_FIELDS = (
    ("thrust", "N"), ("drag_driver", "N"), ("drag_product", "N"), ("damper_l", "N"), ("damper_r", "N"),
    ("stop", "N"), ("offtrack", "-"), ("spare1", "-"), ("spare2", "-"), ("spare3", "-"), ("spare4", "-"),
    ("spare5", "-"),
)
STATE_TOP, STATE_HOOK, STATE_SIDE = 1, 2, 4


def step(x, x0, h0, x1, h1):
    """Adams STEP: h0 for x <= x0, h1 for x >= x1, cubic h0 + (h1-h0)·Δ²(3-2Δ) between (any shape)."""
    x = np.asarray(x, dtype=float)
    d = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
    return h0 + (h1 - h0) * d * d * (3.0 - 2.0 * d)


def impact_force(penetration, rate, k, exponent, damping, dmax):
    """Adams IMPACT normal force [N] from penetration δ [m] (> 0 in contact) and its rate δ̇ [m/s].

    F = max(0, k·δ^e + STEP(δ, 0, 0, dmax, c)·δ̇) for δ > 0, else 0. Damping is zero at first touch
    and full at penetration dmax; the max() keeps the contact from pulling. k in N/m^e, c in N·s/m.
    """
    d = np.asarray(penetration, dtype=float)
    r = np.asarray(rate, dtype=float)
    inside = d > 0
    dp = np.where(inside, d, 0.0)
    f = k * dp**exponent + step(dp, 0.0, 0.0, dmax, damping) * r
    return np.where(inside, np.maximum(f, 0.0), 0.0)


def friction_coefficient(slip_speed, mu_static, mu_dynamic, v_stiction, v_friction):
    """Adams contact friction coefficient, signed like the slip speed [m/s]; friction force = -μ·N.

    |v| < vs: STEP(v, -vs, -μs, vs, μs); vs <= |v| <= vd: STEP(|v|, vs, μs, vd, μd)·sign(v); above: μd·sign(v).
    No true sticking: μ passes through 0 at v = 0.
    """
    v = np.asarray(slip_speed, dtype=float)
    a = np.abs(v)
    sgn = np.where(v > 0, 1.0, -1.0)
    low = step(v, -v_stiction, -mu_static, v_stiction, mu_static)
    mid = step(a, v_stiction, mu_static, v_friction, mu_dynamic) * sgn
    return np.where(a < v_stiction, low, np.where(a <= v_friction, mid, mu_dynamic * sgn))


def static_penetration(load, k, exponent, points=2):
    """Penetration [m] at which `points` contact points share a static normal load [N]."""
    return (np.asarray(load, dtype=float) / points / k) ** (1.0 / exponent)
