"""The shape of every refusal: ``main(argv)`` returns 2 with one line on stderr, no traceback."""

from __future__ import annotations

from qcm_jax import cli


def assert_refused(argv, capsys, *words) -> str:
    """Run ``qcm-jax argv`` in-process; it must exit 2 with one ``qcm-jax: error:`` line on
    stderr holding every one of ``words``. Returns that line."""
    capsys.readouterr()
    assert cli.main(list(argv)) == 2
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcm-jax: error: "), lines
    assert "Traceback" not in err
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]
