"""CLI runs that several test modules make: one argument list, so that the programs they
compile are compiled once per session (the physics is data, but the optimizer's programs still
hold the vehicle as a constant, so even the vehicle is shared)."""

# optimize at its smallest, with a heavier car than the paper's (m_s = 400 kg: F_stat = 4,000 N,
# safety limit 1,000 N), as CLI users run it (x64 off): tests/test_float32_path.py and
# tests/test_figure_limits.py.
SMALL_OPTIMIZE = ["optimize", "--sprung-mass", "400", "--length", "30", "--pop", "8",
                  "--generations", "3", "--no-grid", "--no-polish", "--quiet"]
