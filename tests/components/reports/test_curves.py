"""Loss-curve ends (read by the checkpoint metadata and check) against a plain slice-and-mean; the caption."""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.reports.curves import curve_png, loss_caption, loss_ends
from components.reports.markdown import PNG_SIGNATURE


@pytest.mark.parametrize("S", [1, 19, 20, 21, 40, 1000, 3001])
def test_loss_ends_average_the_first_and_last_5_percent(S):
    y = np.random.default_rng(S).normal(size=S)
    n = max(1, S // 20)
    first, last = loss_ends(list(y))
    assert first == pytest.approx(sum(y[:n]) / n) and last == pytest.approx(sum(y[-n:]) / n)


def test_a_non_finite_loss_makes_its_end_nan():
    y = [5.0] * 40
    y[1] = math.nan
    first, last = loss_ends(y)
    assert math.isnan(first) and last == 5.0
    y[-1] = math.inf
    assert math.isnan(loss_ends(y)[1])


@pytest.mark.parametrize(("losses", "fraction"), [([], 0.05), ([1.0, 2.0], 0.0), ([1.0, 2.0], 0.6)])
def test_bad_input_raises(losses, fraction):
    with pytest.raises(ValueError):
        loss_ends(losses, fraction)


def test_caption_names_the_steps_and_both_ends():
    y = np.linspace(2.0, 1.0, 200)
    caption = loss_caption(y, "Eq. (6) loss")
    first, last = loss_ends(y)
    assert caption.startswith("Eq. (6) loss of each of the 200 optimizer steps")
    assert f"{first:.4g}" in caption and f"{last:.4g}" in caption
    assert curve_png({"a": y}, "loss", "t").startswith(PNG_SIGNATURE)
