"""Tests of components/selectors/rules.py: eq. (16)-(17) and Greedy, UCB, TS by hand-made tables."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, stats

from components.selectors.rules import RULES, greedy_changed, lcb_score, rule_changed, rule_scores, select

# Three contexts, three experts. Row 0: expert 0 best on average but very uncertain. Row 1: a tie in
# mean broken by the width. Row 2: expert 2 best on every score.
MEAN = np.array([[-10.0, -11.0, -12.0], [-15.0, -15.0, -16.0], [-20.0, -19.0, -14.0]])
STD = np.array([[3.0, 0.5, 0.1], [2.0, 1.0, 0.1], [0.5, 0.5, 0.5]])


@pytest.mark.parametrize(
    "rule, lam, expected",
    [
        ("greedy", 1.0, [0, 0, 2]),  # argmax mean; the tie in row 1 goes to the lower index
        ("lcb", 1.0, [1, 1, 2]),  # mean - std: [-13, -11.5, -12.1], [-17, -16, -16.1], [., ., -14.5]
        ("lcb", 0.0, [0, 0, 2]),  # lambda = 0 is greedy
        ("lcb", 3.0, [2, 2, 2]),  # [-19, -12.5, -12.3], [-21, -18, -16.3]
        ("ucb", 1.0, [0, 0, 2]),  # mean + std: [-7, -10.5, -11.9], [-13, -14, -15.9]
        ("ucb", 0.1, [0, 0, 2]),
    ],
)
def test_rules_choose_as_their_formulas_say(rule: str, lam: float, expected: list[int]) -> None:
    k = select(rule, MEAN, STD, lam)
    assert k.dtype == np.int64
    np.testing.assert_array_equal(k, expected)


# Optimism changes the answer: expert 1 is worse on average but far wider. Row 0: a mean gap of 1 against a
# width gap of 2.9 (UCB picks 1 from lam > 0.34); row 1: a mean gap of 0.2 (UCB picks 1 from lam > 0.069).
MEAN_U = np.array([[-10.0, -11.0, -12.0], [-10.0, -10.2, -12.0]])
STD_U = np.array([[0.1, 3.0, 0.1], [0.1, 3.0, 0.1]])


@pytest.mark.parametrize(
    "rule, lam, expected",
    [
        ("greedy", 1.0, [0, 0]),
        ("lcb", 1.0, [0, 0]),  # mean - std: [-10.1, -14, -12.1], [-10.1, -13.2, -12.1]
        ("ucb", 1.0, [1, 1]),  # mean + std: [-9.9, -8, -11.9], [-9.9, -7.2, -11.9]
        ("ucb", 0.1, [0, 1]),  # [-9.99, -10.7, -11.99], [-9.99, -9.9, -11.99]
        ("ucb", 0.05, [0, 0]),  # [-9.995, -10.85, -11.995], [-9.995, -10.05, -11.995]
    ],
)
def test_ucb_differs_from_greedy_where_the_width_outweighs_the_mean(
    rule: str, lam: float, expected: list[int]
) -> None:
    np.testing.assert_array_equal(select(rule, MEAN_U, STD_U, lam), expected)


def test_ucb_score_is_mean_plus_lam_std() -> None:
    np.testing.assert_array_equal(rule_scores("ucb", MEAN_U, STD_U, 0.7), MEAN_U + 0.7 * STD_U)
    np.testing.assert_array_equal(rule_scores("lcb", MEAN_U, STD_U, 0.7), MEAN_U - 0.7 * STD_U)


@pytest.mark.parametrize("lam", [0.0, 0.5, 2.0])
def test_lcb_score_is_eq_16(lam: float) -> None:
    np.testing.assert_array_equal(lcb_score(MEAN, STD, lam), MEAN - lam * STD)
    np.testing.assert_array_equal(select("lcb", MEAN, STD, lam), np.argmax(MEAN - lam * STD, axis=1))


def test_thompson_sampling_is_seed_reproducible() -> None:
    a = select("ts", MEAN, STD, 1.0, np.random.default_rng(7))
    b = select("ts", MEAN, STD, 1.0, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    many = [select("ts", MEAN, STD, 1.0, np.random.default_rng(s)) for s in range(50)]
    assert len({tuple(x) for x in many}) > 1


def _win_probabilities(mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """P(draw k is the largest) for independent Gaussians: int pdf_k(x) prod_{j != k} cdf_j(x) dx."""

    def integrand(x: float, k: int) -> float:
        others = [stats.norm.cdf(x, mean[j], std[j]) for j in range(len(mean)) if j != k]
        return stats.norm.pdf(x, mean[k], std[k]) * np.prod(others)

    lo, hi = (mean - 12 * std).min(), (mean + 12 * std).max()
    return np.array(
        [
            integrate.quad(integrand, lo, hi, args=(k,), points=list(mean), limit=200)[0]
            for k in range(len(mean))
        ]
    )


@pytest.mark.parametrize("row", [0, 1])
def test_thompson_choice_frequencies_match_gaussian_probabilities(row: int) -> None:
    B = 100_000
    mean, std = np.repeat(MEAN[row : row + 1], B, 0), np.repeat(STD[row : row + 1], B, 0)
    k = select("ts", mean, std, 1.0, np.random.default_rng(row))
    freq = np.bincount(k, minlength=3) / B
    p = _win_probabilities(MEAN[row], STD[row])
    assert p.sum() == pytest.approx(1.0, abs=1e-6)
    # 5 binomial standard errors.
    assert (np.abs(freq - p) <= 5 * np.sqrt(p * (1 - p) / B) + 1e-4).all(), (freq, p)


def test_greedy_accepts_missing_std_and_inputs_are_not_mutated() -> None:
    mean, std = MEAN.copy(), STD.copy()
    np.testing.assert_array_equal(select("greedy", mean, None, 1.0), [0, 0, 2])
    select("lcb", mean, std, 1.0)
    select("ts", mean, std, 1.0, np.random.default_rng(0))
    np.testing.assert_array_equal(mean, MEAN)
    np.testing.assert_array_equal(std, STD)


@pytest.mark.parametrize(
    "args, error",
    [
        (("lcb", MEAN, None, 1.0), ValueError),
        (("ucb", MEAN, -STD, 1.0), ValueError),
        (("lcb", MEAN, STD[:2], 1.0), ValueError),
        (("lcb", MEAN, STD, -1.0), ValueError),
        (("ts", MEAN, STD, 1.0, None), TypeError),
        (("ts", MEAN, STD, 1.0, 3), TypeError),
        (("softmax", MEAN, STD, 1.0), ValueError),
        (("greedy", MEAN[0], None, 1.0), ValueError),
    ],
)
def test_bad_arguments_raise(args, error) -> None:
    with pytest.raises(error):
        rule_scores(*args)


@pytest.mark.parametrize(
    "args, error, message",
    [
        (
            ("softmax", MEAN, STD, 1.0),
            ValueError,
            r"^rule must be one of \('greedy', 'lcb', 'ucb', 'ts'\), got 'softmax'$",
        ),
        (("greedy", MEAN[0], None, 1.0), ValueError, r"^mean must be \(B, K\), got shape \(3,\)$"),
        (
            ("ucb", MEAN, None, 1.0),
            ValueError,
            r"^rule 'ucb' needs std \(B, K\); only 'greedy' works without it$",
        ),
        (
            ("lcb", MEAN, STD[:2], 1.0),
            ValueError,
            r"^std must be non-negative with the shape of mean \(3, 3\), got \(2, 3\)$",
        ),
        (("ts", MEAN, STD, 1.0, 3), TypeError, r"^rule 'ts' needs rng: np.random.Generator, got int$"),
        (("lcb", MEAN, STD, -1.0), ValueError, r"^lam must be >= 0, got -1.0$"),
    ],
)
def test_error_messages_name_the_argument(args, error, message) -> None:
    with pytest.raises(error, match=message):
        rule_scores(*args)


def test_zero_width_is_allowed_and_scores_are_float64() -> None:
    std = STD.copy()
    std[:, 0] = 0.0
    np.testing.assert_array_equal(rule_scores("lcb", MEAN, std, 2.0), MEAN - 2.0 * std)
    ints = rule_scores("greedy", np.array([[1, 3, 2]]), None, 0.0)
    assert ints.dtype == np.float64
    m32, s32 = MEAN.astype(np.float32) + np.float32(0.1), STD.astype(np.float32) * np.float32(0.3)
    wide = m32.astype(np.float64), s32.astype(np.float64)
    for rule in ("lcb", "ucb"):
        got = rule_scores(rule, m32, s32, 0.7)
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, rule_scores(rule, *wide, 0.7))


def test_thompson_draw_is_mean_plus_std_times_the_generators_normals() -> None:
    got = rule_scores("ts", MEAN, STD, 1.0, np.random.default_rng(3))
    np.testing.assert_array_equal(got, MEAN + STD * np.random.default_rng(3).standard_normal(MEAN.shape))


def test_rule_names() -> None:
    assert RULES == ("greedy", "lcb", "ucb", "ts")


@pytest.mark.parametrize(
    "rule, lam, expected",
    [
        ("greedy", 1.0, [False, False, False]),  # Greedy never changes itself, ties included (row 1)
        ("lcb", 0.0, [False, False, False]),  # lambda = 0 is Greedy
        ("lcb", 1.0, [True, True, False]),  # the widths of rows 0 and 1 move the choice to expert 1
        ("ucb", 1.0, [False, False, False]),  # optimism keeps the uncertain expert 0
    ],
)
def test_rule_changed_marks_the_contexts_where_the_width_moved_the_choice(
    rule: str, lam: float, expected: list[bool]
) -> None:
    changed = rule_changed(rule, MEAN, STD, lam)
    assert changed.dtype == np.bool_
    np.testing.assert_array_equal(changed, expected)
    np.testing.assert_array_equal(changed, select(rule, MEAN, STD, lam) != select("greedy", MEAN, None, 0.0))


def test_rule_changed_is_never_set_when_every_width_is_equal() -> None:
    """Equal widths shift every score alike: LCB and UCB keep Greedy's order everywhere."""
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(500, 3))
    std = np.full_like(mean, 0.7)
    for rule in ("lcb", "ucb"):
        assert not rule_changed(rule, mean, std, 2.0).any()
    assert rule_changed("lcb", mean, rng.uniform(0, 2, size=mean.shape), 1.0).mean() > 0.1


def test_thompson_changes_some_choices_and_greedy_changed_checks_shapes() -> None:
    changed = rule_changed("ts", MEAN, STD, 1.0, np.random.default_rng(0))
    assert changed.shape == (3,)
    draws = np.stack([rule_changed("ts", MEAN, STD, 1.0, np.random.default_rng(s)) for s in range(200)])
    assert 0.0 < draws[:, 0].mean() < 1.0  # expert 0's width (3 nats) often reorders row 0
    with pytest.raises(ValueError, match="need mean"):
        greedy_changed(MEAN, np.zeros(2, dtype=np.int64))
