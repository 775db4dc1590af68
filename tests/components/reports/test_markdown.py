"""Markdown pictures (data URI round trip, alt text, caption, escaping) and rounding of metadata numbers."""

from __future__ import annotations

import base64
import math
import re
from collections import namedtuple

import numpy as np
import pytest

from components.reports.markdown import PNG_SIGNATURE, markdown_image, round_floats

PNG = PNG_SIGNATURE + b"\x00\x00\x00\rIHDR rest of a file"

IMAGE = re.compile(r'^!\[(?P<alt>.*)\]\(data:image/png;base64,(?P<data>[A-Za-z0-9+/=]+) "(?P<title>.*)"\)$')


def test_image_round_trips_with_alt_title_and_caption():
    md = markdown_image(PNG, "Training curve of diffusion_checkpoint", "Eq. (6) loss per step.")
    image, blank, caption = md.split("\n")
    match = IMAGE.match(image)
    assert match is not None and blank == ""
    assert base64.b64decode(match["data"]) == PNG
    assert match["alt"] == match["title"] == "Training curve of diffusion_checkpoint"
    assert caption == "*Eq. (6) loss per step.*"


def test_markup_in_alt_and_caption_is_escaped():
    md = markdown_image(PNG, 'plan [a] "b"', "wall *thick* in_x")
    image, _, caption = md.split("\n")
    assert image.startswith(r"![plan \[a\] " + '"b"](')
    assert image.endswith(" \"plan [a] 'b'\")")
    assert caption == r"*wall \*thick\* in\_x*"


@pytest.mark.parametrize(
    ("png", "alt", "caption", "match"),
    [
        (b"GIF89a....", "a", "b", "PNG"),
        (b"", "a", "b", "PNG"),
        ("not bytes", "a", "b", "PNG"),
        (PNG, " ", "b", "alt text"),
        (PNG, "a", "", "alt text"),
    ],
)
def test_bad_image_input_raises(png, alt, caption, match):
    with pytest.raises(ValueError, match=match):
        markdown_image(png, alt, caption)


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        (0.0123456789, 0.01235),
        (1234.56789, 1235.0),
        (-98765.4321, -98770.0),
        (3.0, 3.0),
        (np.float64(2.718281828), 2.718),
        (np.float32(0.333333343), 0.3333),
        (7, 7),
        (np.int64(12345678), 12345678),
        (True, True),
        (np.bool_(True), np.bool_(True)),
        ("0.123456789", "0.123456789"),
        ({"a": 1.23456, "b": [2.34567, (3.45678, "x")]}, {"a": 1.235, "b": [2.346, (3.457, "x")]}),
    ],
)
def test_round_floats_to_four_significant_digits(value, expected):
    out = round_floats(value)
    assert out == expected and type(out) is type(expected)


def test_round_floats_leaves_non_finite_and_honours_digits():
    out = round_floats({"nan": math.nan, "inf": math.inf, "x": 0.987654})
    assert math.isnan(out["nan"]) and out["inf"] == math.inf and out["x"] == 0.9877
    assert round_floats(0.987654, digits=2) == 0.99
    with pytest.raises(ValueError, match="digits"):
        round_floats(1.0, digits=0)


def test_round_floats_leaves_named_tuples_alone():
    Pair = namedtuple("Pair", "a b")
    pair = Pair(1.23456, 2.0)
    assert round_floats({"p": pair})["p"] is pair
