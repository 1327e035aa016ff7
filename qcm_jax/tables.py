"""Result tables: simulation metrics with their coordinates and criteria, as named columns.

One row per simulation (design × road seed), ready for CSV, JSON or the terminal. The
criteria (comfort label, safety margin R, safe flag) are added here, from the numbers only.
"""

from __future__ import annotations

import numpy as np

from qcm_jax import criteria

__all__ = ["simulation_columns", "format_table", "markdown_table"]


def simulation_columns(metrics, fn, xi, k_s, b_s, seeds, *, speed, road_k, static_force) -> dict:
    """Columns of the per-simulation table, each ``(n_seeds · n_designs,)``, seed-major.

    Args:
        metrics: :class:`~qcm_jax.simulate.Metrics` with fields ``(n_seeds, n_designs)``.
        fn, xi, k_s, b_s: ``(n_designs,)`` design coordinates (Hz, -, N/m, N·s/m).
        seeds: ``(n_seeds,)`` road seeds.
        speed: m/s; road_k: the eq. 15 K actually used; static_force: F_stat in N.
    """
    n_seeds, n_designs = np.shape(metrics.acc_rms)

    def per_design(x):
        return np.tile(np.asarray(x), n_seeds)

    def field(name):
        return np.asarray(getattr(metrics, name), dtype=np.float64).reshape(-1)

    acc, fdyn = field("acc_rms"), field("fdyn_rms")
    status = np.asarray(metrics.status).reshape(-1)
    return {
        "f_ns": per_design(fn),
        "xi": per_design(xi),
        "k_s": per_design(k_s),
        "b_s": per_design(b_s),
        "seed": np.repeat(np.asarray(seeds), n_designs),
        "speed": np.full(acc.shape, float(speed)),
        "road_k": np.full(acc.shape, float(road_k)),
        "acc_rms": acc,
        "fdyn_rms": fdyn,
        "travel_rms": field("travel_rms"),
        "fdyn_max": field("fdyn_max"),
        "travel_max": field("travel_max"),
        "liftoff_fraction": field("liftoff_fraction"),
        "safety_margin": criteria.safety_margin(fdyn, static_force),
        "comfort": criteria.comfort_label(acc),
        "safe": criteria.is_safe(fdyn, static_force),
        "status": np.where(status == 0, "ok", "nonfinite"),
    }


def format_table(columns: dict, names=None, *, max_rows: int = 40,
                 more: str = "write them all with --out DIR or --json") -> str:
    """A fixed-width text table of the chosen columns; long tables are cut with a note."""
    names = names or list(columns)
    n = len(next(iter(columns.values())))
    shown = min(n, max_rows)

    def cell(v):
        if isinstance(v, (np.floating, float)):
            return "nan" if not np.isfinite(v) else f"{v:.4g}"
        if isinstance(v, (np.bool_, bool)):
            return "yes" if v else "no"
        return str(v)

    body = [[cell(columns[c][i]) for c in names] for i in range(shown)]
    widths = [max([len(c)] + [len(r[j]) for r in body]) for j, c in enumerate(names)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(names, widths))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(r, widths)) for r in body]
    if n > shown:
        lines.append(f"... {n - shown} more row{'s' if n - shown > 1 else ''} ({more})")
    return "\n".join(lines)


def markdown_table(columns: dict, names, headers=None, formats=None) -> str:
    """A GitHub-style Markdown table; ``formats`` maps a column to a format spec."""
    headers = headers or names
    formats = formats or {}
    n = len(columns[names[0]])
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(names)]
    for i in range(n):
        cells = []
        for c in names:
            v = columns[c][i]
            if isinstance(v, (float, np.floating)):
                cells.append("nan" if not np.isfinite(v) else format(v, formats.get(c, ".4g")))
            elif isinstance(v, (bool, np.bool_)):
                cells.append("yes" if v else "")
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
