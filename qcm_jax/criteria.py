"""Comfort and safety criteria: ISO 2631 comfort scale (Table 1), safety margin R (eq. 3).

Nothing here knows about vehicles or simulation: numbers in, labels and flags out.

Comfort. Table 1's bands overlap (0.315–0.63, 0.5–1, 0.8–1.6, 1.25–2.5, > 2 m/s²), so a value
such as 0.55 m/s² belongs to two of them. We use the reading the paper itself applies in its
Table 5: 0.55 and 0.61 → "slightly comfortable" (*), 0.65, 0.74 and 0.76 → "a little
comfortable" (**), 0.89 → "uncomfortable" (***). Those assignments fix the boundaries 0.315,
0.63 and 0.8 m/s² (all of the paper's 63 labels but one, row 11's 0.64*, follow them); beyond the
paper's range we continue with the lower limits of the next bands, 1.25 and 2.0 m/s².

Safety. R = (F_stat − F_dyn,crit)/F_stat (eq. 3) with F_dyn,crit the RMS dynamic tyre force;
safe travel asks R ≥ 0.75, i.e. F_dyn ≤ 25 % of F_stat: 625 N for the paper's F_stat = m_s·g
= 250 kg · 10 m/s² (eq. 19).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "COMFORT_BOUNDS",
    "COMFORT_LABELS",
    "COMFORT_INDICATORS",
    "COMFORT_LIMIT",
    "SAFE_MARGIN",
    "comfort_level",
    "comfort_label",
    "comfort_indicator",
    "safety_margin",
    "safety_limit",
    "is_safe",
]

COMFORT_BOUNDS = (0.315, 0.63, 0.8, 1.25, 2.0)  # m/s², upper edges of levels 0 … 4
COMFORT_LABELS = (
    "comfortable",
    "slightly comfortable",
    "a little comfortable",
    "uncomfortable",
    "very uncomfortable",
    "extremely uncomfortable",
)
COMFORT_INDICATORS = ("", "*", "**", "***", "****", "*****")  # the paper's Table 5 marks
COMFORT_LIMIT = COMFORT_BOUNDS[0]  # m/s²: "comfortable" below this
SAFE_MARGIN = 0.75  # eq. 3: R ≥ 0.75 for safe travel


def comfort_level(acc_rms) -> np.ndarray:
    """Comfort level 0 … 5 (index into :data:`COMFORT_LABELS`) of RMS accelerations in m/s².

    NaN gives −1 (no level).
    """
    acc = np.asarray(acc_rms, dtype=np.float64)
    level = np.searchsorted(np.asarray(COMFORT_BOUNDS), acc, side="right")
    return np.where(np.isfinite(acc), level, -1)


def comfort_label(acc_rms) -> np.ndarray:
    """Table 1 label of each RMS acceleration (m/s²); "failed" for NaN."""
    labels = np.asarray(COMFORT_LABELS + ("failed",), dtype=object)
    return labels[comfort_level(acc_rms)].astype(str)


def comfort_indicator(acc_rms) -> np.ndarray:
    """The paper's Table 5 indicator: "", "*", "**", "***", …; "?" for NaN."""
    marks = np.asarray(COMFORT_INDICATORS + ("?",), dtype=object)
    return marks[comfort_level(acc_rms)].astype(str)


def safety_margin(fdyn_rms, static_force) -> np.ndarray:
    """R = 1 − F_dyn / F_stat (eq. 3); F_dyn and F_stat in N."""
    return 1.0 - np.asarray(fdyn_rms, dtype=np.float64) / _number(static_force)


def safety_limit(static_force, margin: float = SAFE_MARGIN) -> float:
    """Largest RMS dynamic force that is safe, N: (1 − R_min)·F_stat (625 N in the paper)."""
    return (1.0 - margin) * _number(static_force)


def is_safe(fdyn_rms, static_force, margin: float = SAFE_MARGIN) -> np.ndarray:
    """True where F_dyn ≤ (1 − R_min)·F_stat (eq. 19); False for NaN."""
    f = np.asarray(fdyn_rms, dtype=np.float64)
    return np.isfinite(f) & (f <= safety_limit(static_force, margin))


def _number(x):
    """A float for one number (so messages print it plainly), a float64 array otherwise (a
    static load per design, when a mass is a design variable)."""
    x = np.asarray(x, np.float64)
    return float(x) if x.ndim == 0 else x
