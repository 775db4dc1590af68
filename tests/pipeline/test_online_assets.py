"""pipeline/assets/online.py: each online run starts from its own heads, reads what its feedback window
depends on, and takes the window its heads were fitted on."""

import pytest

from params import load_profile, profile_path
from pipeline.assets.online import ONLINE_PARAMS, ONLINE_STARTS
from pipeline.versioning import ParamsView, UndeclaredParamsRead

SMOKE = load_profile(profile_path("smoke"))


def _view(start, profile=SMOKE) -> ParamsView:
    return ParamsView(profile, ONLINE_PARAMS + start.reads, start.asset)


def test_each_run_starts_from_its_heads_and_feeds_its_row():
    by_asset = {s.asset: s for s in ONLINE_STARTS}
    assert set(by_asset) == {"online_vbll", "online_vbll_cf"}
    for start in ONLINE_STARTS:
        assert start.spec.selector_asset == start.asset and start.curve == f"{start.asset}_curve"
    assert (by_asset["online_vbll"].heads, by_asset["online_vbll"].offline_row) == ("vbll_heads", "VBLL-rule")
    cf = by_asset["online_vbll_cf"]
    assert (cf.heads, cf.offline_row, cf.spec.labels) == (
        "vbll_cf_heads",
        "VBLL-CF-rule (ours)",
        "counterfactual",
    )
    assert len({s.prefix for s in ONLINE_STARTS}) == len(ONLINE_STARTS)


def test_the_feedback_window_is_the_one_the_heads_were_fitted_on():
    paper, cf = (next(s for s in ONLINE_STARTS if s.asset == a) for a in ("online_vbll", "online_vbll_cf"))
    assert paper.window(_view(paper)) is None  # the paper's labels: the T_act steps that ran
    with pytest.raises(UndeclaredParamsRead):  # its code version does not hash the counterfactual window
        _ = _view(paper).selectors.counterfactual_label
    long = SMOKE.model_copy(
        update={
            "data": SMOKE.data.model_copy(update={"counterfactual_horizon": 13}),
            "selectors": SMOKE.selectors.model_copy(update={"counterfactual_label": "long"}),
        }
    )
    assert cf.window(_view(cf, long)) == 13
    short = long.model_copy(
        update={"selectors": long.selectors.model_copy(update={"counterfactual_label": "short"})}
    )
    assert cf.window(_view(cf, short)) is None
