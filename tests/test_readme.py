"""The README speaks to a user: it cites the paper by its title (not a file the user does not
have), and its timings name the machine they were measured on."""

from __future__ import annotations

import re
from pathlib import Path

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()
TITLE = ("Modeling and optimizing a vehicle suspension considering user safety and comfort in an "
         "irregular road")


def test_the_paper_is_cited_by_its_title():
    assert "../shared" not in README and "paper.txt" not in README
    assert TITLE in " ".join(README.split())


def test_timings_name_the_machine():
    text = " ".join(README.split())
    assert re.search(r"measured on the project's test machine: .*Xeon.*2 cores|2 cores of an "
                     r"Intel Xeon", text)
    # Every sentence with a duration in seconds or minutes, or a speed-up, says where.
    sentences = re.split(r"(?<=[.;])\s+(?=[A-Z(`])", text)
    timed = [s for s in sentences
             if re.search(r"\d\s?s\b(?! road)|\bminutes?\b|\d×", s) and "dt" not in s
             and "given up" not in s]  # a time-out is a setting, not a measurement
    assert timed
    for sentence in timed:
        assert re.search(r"test machine|this machine|2-core", sentence), sentence[:160]


def test_the_python_examples_run_as_written():
    # The README's Python blocks, in order, as one program (the second uses the first's
    # imports), with the Monte Carlo line's 100,000 roads cut to 1,000 to keep the suite fast.
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert len(blocks) >= 2
    code = "\n".join(blocks)
    assert "range(100_000)" in code
    namespace: dict = {}
    exec(compile(code.replace("range(100_000)", "range(1_000)"), "README.md", "exec"), namespace)
    assert namespace["m"].acc_rms.shape == (32, 100)
    assert namespace["mc"].acc_rms.shape == (1_000, 1)
    import jax
    import numpy as np

    grad = float(jax.grad(namespace["comfort"])(250.0))
    assert np.isfinite(grad) and grad < 0  # a heavier body, the same spring: a softer ride
