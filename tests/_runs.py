"""CLI runs that several test modules make: one argument list, so that the programs they
compile are compiled once per session (the numbers of the physics are data: only shapes, such
as the population and the road's samples, and x64 make new programs)."""

# optimize at its smallest, with a heavier car than the paper's (m_s = 400 kg: F_stat = 4,000 N,
# safety limit 1,000 N), as CLI users run it (x64 off): tests/test_float32_path.py,
# tests/test_figure_limits.py and, with more generations and checkpoints (which compile
# nothing new), tests/test_resume.py.
SMALL_PROBLEM = ["optimize", "--sprung-mass", "400", "--length", "30", "--pop", "8",
                 "--no-grid", "--no-polish", "--quiet"]
SMALL_OPTIMIZE = [*SMALL_PROBLEM, "--generations", "3"]
