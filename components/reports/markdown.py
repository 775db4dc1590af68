"""Markdown for asset metadata: an embedded PNG with its alt text and caption; numbers rounded for display."""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["PNG_SIGNATURE", "markdown_image", "round_floats"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
"""The eight bytes every PNG file starts with."""


def _escape(text: str, chars: str) -> str:
    for c in "\\" + chars:
        text = text.replace(c, "\\" + c)
    return text


def markdown_image(png: bytes, alt: str, caption: str) -> str:
    """A picture for the Dagster UI: the PNG as a base64 data URI, and its caption in italics below it.

    Args:
        png: PNG bytes.
        alt: what the picture is, in a few words (the image's alternative text and hover title).
        caption: one or two sentences saying what is drawn (axes, colours, which episode or plan).

    Returns:
        `![alt](data:image/png;base64,... "alt")`, a blank line, and `*caption*`.

    Raises:
        ValueError: if `png` does not start with the PNG signature, or `alt` or `caption` is blank.
    """
    if not isinstance(png, bytes | bytearray) or not png.startswith(PNG_SIGNATURE):
        raise ValueError("png must be PNG bytes (starting with the PNG signature)")
    if not (isinstance(alt, str) and alt.strip() and isinstance(caption, str) and caption.strip()):
        raise ValueError(f"a picture needs a non-blank alt text and caption, got {alt!r} and {caption!r}")
    data = base64.b64encode(png).decode("ascii")
    title = alt.strip().replace('"', "'")
    image = f'![{_escape(alt.strip(), "[]")}](data:image/png;base64,{data} "{title}")'
    return f"{image}\n\n*{_escape(caption.strip(), '*_')}*"


def round_floats(value: Any, digits: int = 4) -> Any:
    """`value` with every float rounded to `digits` significant digits, inside dicts, lists and tuples.

    Ints, bools, strings, non-finite floats and other objects (e.g. Dagster MetadataValues, which are named
    tuples) are returned unchanged; numpy scalars become Python numbers; a mapping comes back as a dict.

    Args:
        value: a number, string, or a (nested) dict / list / tuple of them.
        digits: significant digits, >= 1.

    Returns:
        The same structure with rounded floats, e.g. 0.0123456 -> 0.01235, 1234.567 -> 1235.0.

    Raises:
        ValueError: if `digits` < 1.
    """
    if digits < 1:
        raise ValueError(f"digits must be >= 1, got {digits}")
    if isinstance(value, float):
        return float(f"{value:.{digits}g}") if math.isfinite(value) else value
    if isinstance(value, Mapping):
        return {k: round_floats(v, digits) for k, v in value.items()}
    if type(value) in (list, tuple):  # not tuple subclasses: Dagster's MetadataValues are named tuples
        return type(value)(round_floats(v, digits) for v in value)
    if isinstance(value, np.generic) and not isinstance(value, np.bool_):
        return round_floats(value.item(), digits)
    return value
