"""Assertions several test files share."""

from __future__ import annotations

import pytest


def one_line(exc: pytest.ExceptionInfo[BaseException], *words: str) -> str:
    """The error's message, asserted to be one line holding every one of ``words``."""
    text = str(exc.value)
    assert "\n" not in text, text
    for w in words:
        assert w in text, f"{w!r} not in {text!r}"
    return text
