"""Checks shared by the tests of lightpen's HTML reports."""

from __future__ import annotations

import re


def embedded_images(page: str) -> list[str]:
    """The page's image sources, after checking that it is self-contained: an HTML document
    with no script, no stylesheet link, no frame, no import and no address outside it."""
    assert page.startswith("<!DOCTYPE html>")
    low = page.lower()
    assert "http://" not in low and "https://" not in low
    assert "<script" not in low and "<link" not in low and "url(" not in low
    assert "<iframe" not in low and "@import" not in low
    srcs = re.findall(r'src="([^"]*)"', page)
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    return srcs
