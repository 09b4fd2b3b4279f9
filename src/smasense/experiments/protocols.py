"""Voltage protocols of the study as concrete piecewise-linear profiles (D8).

The study shows its protocols only as pictures (Figs 3.14, 4.6, 5.11). The profiles below
are the voltage of the supply across wire plus R0 = 5 Ω (0-20 V), as turning points
(time [s], voltage [V]) joined by straight lines:

- ``partial-heating``: one full cycle (a 20 V plateau, full reverse and forward
  transformation), then three heating triangles of decreasing amplitude (17, 15.5, 14 V)
  that stop the reverse transformation part-way (on the Table 4.3 wire ξ falls to 0.21,
  0.47 and 0.73);
- ``partial-cooling``: full heating to 20 V, then three cooling dips of increasing depth
  (to 12.5, 11 and 9.5 V) that stop the forward transformation part-way (ξ rises to 0.07,
  0.22 and 0.50), then full heating again and a full cool-down.

- ``triangular-partial-heating``, ``triangular-partial-cooling``: the manipulator's
  triangular versions (Fig. 5.11), levels chosen on the Table 5.3 set-up;
- ``non-proportional``: one slow ramp that takes the manipulator, set up at θ0 = -5.8°,
  past the angle of largest wire stress and back (Fig. 5.32a);
- ``calibration``: not the study's; the run with a laser that fits a baseline map
  (``smasense calibrate-map``) or a preset: two full cycles, one partial heating and one
  partial cooling at levels the matrix does not use.

At rest the supply stays at 1 V, not 0 V: the divider then still measures the wire's
resistance (R_sma = R0 (V_t - V_r)/V_r needs V_r > 0), while heating the wire by well under
1 K. Every level is a keyword argument, so a scenario can scale or reshape a protocol.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

REST_V = 1.0
FULL_V = 20.0


def partial_heating(full_v: float = FULL_V, peaks_v=(17.0, 15.5, 14.0), rest_v: float = REST_V,
                    ramp_s: float = 20.0, plateau_s: float = 10.0, pause_s: float = 5.0):
    pts = [(0.0, rest_v), (pause_s, rest_v)]
    t = pause_s
    ramp_full = 0.75 * ramp_s
    pts += [(t + ramp_full, full_v), (t + ramp_full + plateau_s, full_v),
            (t + 2 * ramp_full + plateau_s, rest_v)]
    t = t + 2 * ramp_full + plateau_s
    for peak in peaks_v:
        pts += [(t + pause_s, rest_v), (t + pause_s + ramp_s, peak),
                (t + pause_s + 2 * ramp_s, rest_v)]
        t += pause_s + 2 * ramp_s
    pts.append((t + 3 * pause_s, rest_v))
    return pts


def partial_cooling(full_v: float = FULL_V, dips_v=(12.5, 11.0, 9.5), rest_v: float = REST_V,
                    ramp_s: float = 15.0, plateau_s: float = 10.0, pause_s: float = 5.0):
    pts = [(0.0, rest_v), (pause_s, rest_v), (pause_s + ramp_s, full_v),
           (pause_s + ramp_s + plateau_s, full_v)]
    t = pause_s + ramp_s + plateau_s
    for dip in dips_v:
        pts += [(t + ramp_s, dip), (t + 2 * ramp_s, full_v), (t + 2 * ramp_s + plateau_s, full_v)]
        t += 2 * ramp_s + plateau_s
    pts += [(t + ramp_s, rest_v), (t + ramp_s + 3 * pause_s, rest_v)]
    return pts


def triangular_partial_heating(full_v: float = FULL_V, peaks_v=(19.0, 18.0, 17.0),
                               rest_v: float = REST_V, ramp_s: float = 20.0,
                               full_hold_s: float = 10.0, pause_s: float = 5.0):
    """Fig. 5.11 (a): a triangle to the supply's maximum (held ``full_hold_s`` so that the
    link reaches its full stroke, about -7°), then triangles of decreasing height, each up
    and down in ``ramp_s`` (on Table 5.3 the link then peaks at about -18°, -24°, -29°)."""
    pts = [(0.0, rest_v), (pause_s, rest_v)]
    t = pause_s
    for i, peak in enumerate((full_v, *peaks_v)):
        hold = full_hold_s if i == 0 else 0.0
        pts.append((t + ramp_s, peak))
        if hold > 0:
            pts.append((t + ramp_s + hold, peak))
        pts += [(t + 2 * ramp_s + hold, rest_v), (t + 2 * ramp_s + hold + pause_s, rest_v)]
        t += 2 * ramp_s + hold + pause_s
    pts.append((t + 2 * pause_s, rest_v))
    return pts


def triangular_partial_cooling(full_v: float = FULL_V, dips_v=(16.5, 15.0, 13.5),
                               rest_v: float = REST_V, ramp_s: float = 20.0,
                               dip_ramp_s: float = 12.0, hold_s: float = 10.0,
                               pause_s: float = 5.0):
    """Fig. 5.11 (b): up to the maximum (held ``hold_s``), triangular dips of increasing
    depth back to it (each followed by ``hold_s`` at the maximum), then down to rest."""
    pts = [(0.0, rest_v), (pause_s, rest_v), (pause_s + ramp_s, full_v),
           (pause_s + ramp_s + hold_s, full_v)]
    t = pause_s + ramp_s + hold_s
    for dip in dips_v:
        pts += [(t + dip_ramp_s, dip), (t + 2 * dip_ramp_s, full_v),
                (t + 2 * dip_ramp_s + hold_s, full_v)]
        t += 2 * dip_ramp_s + hold_s
    pts += [(t + ramp_s, rest_v), (t + ramp_s + 3 * pause_s, rest_v)]
    return pts


def non_proportional(peak_v: float = 20.0, rest_v: float = REST_V, ramp_s: float = 40.0,
                     hold_s: float = 15.0, pause_s: float = 5.0):
    """Fig. 5.32 (a): one slow heating ramp that takes the link past the angle of largest
    wire stress, a hold, and a slow ramp back (the manipulator set up at θ0 = -5.8°)."""
    return [(0.0, rest_v), (pause_s, rest_v), (pause_s + ramp_s, peak_v),
            (pause_s + ramp_s + hold_s, peak_v), (pause_s + 2 * ramp_s + hold_s, rest_v),
            (2 * pause_s + 2 * ramp_s + hold_s + 10.0, rest_v)]


def calibration(full_v: float = FULL_V, partial_peak_v: float = 16.0,
                partial_dip_v: float = 11.75, rest_v: float = REST_V, ramp_s: float = 20.0,
                fast_ramp_s: float = 8.0, plateau_s: float = 10.0, pause_s: float = 10.0):
    """A run with the laser while setting up, to calibrate on (D26): a slow and a fast full
    cycle, a partial heating triangle and a partial cooling dip, at levels between those of
    the case matrix (so that no matrix run is the calibration run again)."""
    pts = [(0.0, rest_v), (pause_s / 2, rest_v)]
    t = pause_s / 2
    for ramp in (ramp_s, fast_ramp_s):  # two full cycles
        pts += [(t + ramp, full_v), (t + ramp + plateau_s, full_v),
                (t + 2 * ramp + plateau_s, rest_v), (t + 2 * ramp + plateau_s + pause_s, rest_v)]
        t += 2 * ramp + plateau_s + pause_s
    pts += [(t + ramp_s, partial_peak_v), (t + 2 * ramp_s, rest_v),
            (t + 2 * ramp_s + pause_s, rest_v)]
    t += 2 * ramp_s + pause_s
    pts += [(t + ramp_s, full_v), (t + ramp_s + plateau_s, full_v)]
    t += ramp_s + plateau_s
    pts += [(t + ramp_s, partial_dip_v), (t + 2 * ramp_s, full_v),
            (t + 2 * ramp_s + plateau_s, full_v), (t + 3 * ramp_s + plateau_s, rest_v),
            (t + 3 * ramp_s + plateau_s + 1.5 * pause_s, rest_v)]
    return pts


PROTOCOLS = {
    "calibration": calibration,
    "partial-heating": partial_heating,
    "partial-cooling": partial_cooling,
    "triangular-partial-heating": triangular_partial_heating,
    "triangular-partial-cooling": triangular_partial_cooling,
    "non-proportional": non_proportional,
}


def protocol_points(name: str, **levels) -> list[tuple[float, float]]:
    try:
        build = PROTOCOLS[name]
    except KeyError:
        raise InputError("voltage.protocol", name,
                         f"unknown protocol; valid: {', '.join(PROTOCOLS)}") from None
    return build(**levels)


def evaluate(points, times: np.ndarray) -> np.ndarray:
    """The piecewise-linear profile at the given times (held after the last point)."""
    t = np.array([p[0] for p in points], dtype=float)
    v = np.array([p[1] for p in points], dtype=float)
    return np.interp(times, t, v)


def partial_windows(name: str, points) -> list[tuple[float, float]]:
    """Time windows of the partial transformations of a protocol, in order.

    partial-heating: each heating triangle after the full cycle, from the rest point before
    it to the rest point after it; partial-cooling: each cooling dip, from the full plateau
    before it to the full voltage after it.
    """
    t = [p[0] for p in points]
    v = [p[1] for p in points]
    windows = []
    if name in ("partial-heating", "triangular-partial-heating"):
        full = max(v)
        after_full = max(i for i, x in enumerate(v) if x == full) + 1
        for i in range(after_full + 1, len(v) - 1):
            if v[i] > v[i - 1] and v[i] > v[i + 1]:
                windows.append((t[i - 1], t[i + 1]))
    elif name in ("partial-cooling", "triangular-partial-cooling"):
        full = max(v)
        for i in range(1, len(v) - 1):
            if v[i] < v[i - 1] and v[i] < v[i + 1] and v[i - 1] == full and v[i + 1] == full:
                windows.append((t[i - 1], t[i + 1]))
    return windows
