"""Checks shared by the CLI failure tests: a one-line error without traceback, and the output lines
that are not a training run's own log lines."""

from __future__ import annotations


def message_lines(out: str) -> list[str]:
    """The output's lines other than a training run's own log lines (``train step ...`` / ``val step ...``,
    printed every log_every steps when there is no progress bar)."""
    return [line for line in out.strip().splitlines() if not line.startswith(("train step ", "val step "))]


def one_line_error(result, *needles: str) -> str:
    """Exit 1, no traceback (printed or escaped), every needle in the output; returns the output."""
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in result.output, (needle, result.output)
    return result.output
