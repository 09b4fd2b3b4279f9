"""Numbers printed in the study's tables, for side-by-side comparison.

The study's "RMS" (Eqs 3.52, 5.29) is printed without the square root (D1); its values
are reproduced here as printed. smasense's tables always give the true root mean square.
Percentages are of δ_max (linear system) or θ_span (manipulator).
"""

# Table 4.4: natural cooling, (rms %, max %, seconds) for EKF and PF
TABLE_4_4 = {
    ("PH-L-natural", "ekf"): (3.67, 9.32, 0.1401),
    ("PH-L-natural", "pf"): (3.67, 9.31, 0.5942),
    ("PC-L-natural", "ekf"): (4.57, 13.97, 0.1322),
    ("PC-L-natural", "pf"): (4.57, 13.89, 0.5751),
}

# Table 4.5: PH I-III at the medium level, EKF and PF
TABLE_4_5 = {
    ("PH-L-I-medium", "ekf"): (7.92, 20.05),
    ("PH-L-I-medium", "pf"): (6.38, 18.10),
    ("PH-L-II-medium", "ekf"): (16.32, 43.83),
    ("PH-L-II-medium", "pf"): (14.76, 38.49),
    ("PH-L-III-medium", "ekf"): (20.16, 53.94),
    ("PH-L-III-medium", "pf"): (17.92, 48.51),
}


def _modified(rows):
    out = {}
    for case, ekf_rms, pf_rms, ekf_max, pf_max in rows:
        out[(case, "ekf-h")] = (ekf_rms, ekf_max)
        out[(case, "pf-h")] = (pf_rms, pf_max)
    return out


# Table 4.6: PH I-III at three levels, modified EKF and PF (with h)
TABLE_4_6 = _modified([
    ("PH-L-I-low", 14.88, 5.72, 44.07, 18.46),
    ("PH-L-II-low", 16.06, 6.52, 42.31, 22.31),
    ("PH-L-III-low", 12.86, 5.90, 38.29, 18.18),
    ("PH-L-I-medium", 14.33, 5.96, 33.86, 18.56),
    ("PH-L-II-medium", 13.15, 6.63, 33.56, 23.44),
    ("PH-L-III-medium", 13.07, 6.69, 29.87, 20.08),
    ("PH-L-I-high", 9.21, 5.55, 28.61, 17.98),
    ("PH-L-II-high", 8.79, 6.11, 34.63, 24.32),
    ("PH-L-III-high", 9.69, 5.76, 31.31, 16.88),
])

# Table 4.7: PC I-III at three levels, modified EKF and PF (with h)
TABLE_4_7 = _modified([
    ("PC-L-I-low", 9.95, 5.62, 27.41, 10.16),
    ("PC-L-II-low", 10.96, 5.54, 23.71, 10.33),
    ("PC-L-III-low", 11.91, 6.64, 16.50, 9.87),
    ("PC-L-I-medium", 10.62, 5.67, 20.38, 9.41),
    ("PC-L-II-medium", 12.13, 6.59, 22.62, 12.14),
    ("PC-L-III-medium", 12.68, 6.87, 30.64, 14.27),
    ("PC-L-I-high", 10.35, 6.53, 21.64, 11.13),
    ("PC-L-II-high", 13.72, 6.65, 29.57, 17.03),
    ("PC-L-III-high", 14.04, 6.41, 25.08, 11.14),
])


def study_value(case: str, estimator: str):
    """(rms %, max %) the study printed for this case and estimator, or None."""
    for table in (TABLE_4_4, TABLE_4_5, TABLE_4_6, TABLE_4_7):
        if (case, estimator) in table:
            return table[(case, estimator)][:2]
    return None
