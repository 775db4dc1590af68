"""Tests of the baseline selectors (moe.py, mlp.py, mc_dropout.py, neuralcb.py) and registry.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from components.selectors.base import Selector
from components.selectors.mc_dropout import fit_mc_dropout
from components.selectors.mlp import fit_mlp_regressor, masked_mse
from components.selectors.moe import fit_moe_gate
from components.selectors.neuralcb import NeuraLCB, _split, design_matrices, fit_neuralcb, layer_signals
from components.selectors.registry import (
    SELECTORS,
    choose_expert,
    fit_selector,
    load_selector,
    save_selector,
)
from params.selectors import MLPSelectorParams, SelectorParams, StandardizationParams, VBLLParams

SMALL = MLPSelectorParams(hidden=32, epochs=60, batch_size=64, lr=3e-3)
SHARED = StandardizationParams()


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """These fits are thousands of tiny steps: with several intra-op threads on shared cores they run 10x
    slower, not faster. Restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _linear_rewards(seed: int, N: int = 900, D: int = 4, noise: float = 0.1):
    rng = np.random.default_rng(seed)
    phi = rng.normal(size=(N, D)).astype(np.float32)
    k = np.arange(N) % 3
    W = rng.normal(size=(3, D))
    r = -15.0 + (phi * W[k]).sum(1) + noise * rng.normal(size=N)
    return phi, r, k, W


def test_moe_learns_a_separable_labelling() -> None:
    rng = np.random.default_rng(0)
    phi = rng.normal(size=(900, 4)).astype(np.float32)
    A = rng.normal(size=(3, 4))
    k = np.argmax(phi @ A.T, axis=1)
    gate = fit_moe_gate(phi, np.zeros(900), k, SMALL, seed=0, standardization=SHARED)
    test = rng.normal(size=(500, 4)).astype(np.float32)
    probs, std = gate.scores(test)
    assert std is None
    np.testing.assert_allclose(probs.sum(1), 1.0, rtol=1e-9)
    accuracy = (choose_expert(gate, "greedy", 1.0, test) == np.argmax(test @ A.T, axis=1)).mean()
    assert accuracy > 0.95


def test_mlp_regression_recovers_a_linear_reward_per_head() -> None:
    phi, r, k, W = _linear_rewards(1)
    reg = fit_mlp_regressor(phi, r, k, SMALL, seed=0, standardization=SHARED)
    test = np.random.default_rng(2).normal(size=(300, 4)).astype(np.float32)
    mean, std = reg.scores(test)
    truth = -15.0 + test @ W.T
    np.testing.assert_array_equal(std, 0.0)
    for head in range(3):
        resid = mean[:, head] - truth[:, head]
        assert 1 - resid.var() / truth[:, head].var() > 0.95
    assert np.abs(mean - truth).mean() < 0.25
    np.testing.assert_array_equal(choose_expert(reg, "greedy", 1.0, test), np.argmax(mean, 1))


@pytest.fixture(scope="module")
def mc_fit():
    phi, r, k, _ = _linear_rewards(3, noise=0.3)
    return phi, fit_mc_dropout(
        phi, r, k, SMALL.model_copy(update={"dropout": 0.2}), seed=0, standardization=SHARED
    )


def test_mc_dropout_std_is_positive_and_reproducible(mc_fit) -> None:
    phi, mc = mc_fit
    mean, std = mc.scores(phi[:50])
    assert (std > 0).all()
    np.testing.assert_array_equal(mc.scores(phi[:50])[1], std)
    fresh = mc.predict(phi[:50], torch.Generator().manual_seed(1))[1]
    assert not np.array_equal(fresh, std)
    again = mc.predict(phi[:50], torch.Generator().manual_seed(1))[1]
    np.testing.assert_array_equal(fresh, again)
    assert mc.mc_passes == SMALL.mc_passes


def test_mc_dropout_std_grows_away_from_training_data(mc_fit) -> None:
    phi, mc = mc_fit
    near = mc.scores(phi[:100])[1].mean()
    far = mc.scores(6.0 * phi[:100])[1].mean()
    assert far > 2.0 * near


@pytest.mark.parametrize("seed", [0, 1])
def test_mc_dropout_std_shrinks_when_data_is_added_where_it_is_measured(seed: int) -> None:
    """Probes at scale 2; the small set covers scale 0.5 only, the large one adds 1200 samples at scale 2.
    (The decrease is modest, 2-10 %: MC dropout's spread depends mostly on the dropout rate.)"""
    rng = np.random.default_rng(seed)
    W = rng.normal(size=(3, 4))
    base = (0.5 * rng.normal(size=(300, 4))).astype(np.float32)
    extra = (2.0 * rng.normal(size=(1200, 4))).astype(np.float32)
    probe = (2.0 * rng.normal(size=(200, 4))).astype(np.float32)
    p = SMALL.model_copy(update={"dropout": 0.2})
    stds = []
    for phi in (base, np.concatenate([base, extra])):
        k = np.arange(len(phi)) % 3
        r = -15.0 + (phi * W[k]).sum(1) + 0.3 * rng.normal(size=len(phi))
        stds.append(fit_mc_dropout(phi, r, k, p, seed, standardization=SHARED).scores(probe)[1].mean())
    assert stds[1] < stds[0]


def test_mc_dropout_mean_tracks_the_reward(mc_fit) -> None:
    phi, mc = mc_fit
    _, r, k, W = _linear_rewards(3, noise=0.3)
    mean, _ = mc.scores(phi[:200])
    truth = -15.0 + phi[:200] @ W.T
    assert np.abs(mean - truth).mean() < 0.5


@pytest.fixture(scope="module", params=["network", "last_layer"])
def neuralcb_fit(request):
    phi, r, k, _ = _linear_rewards(4, N=300)
    p = MLPSelectorParams(
        hidden=8,
        epochs=40,
        batch_size=64,
        lr=3e-3,
        neuralcb_beta=2.0,
        neuralcb_reg=0.5,
        neuralcb_gradient=request.param,
    )
    return phi, r, k, fit_neuralcb(phi, r, k, p, seed=0, standardization=SHARED)


def test_neuralcb_width_matches_brute_force_autograd(neuralcb_fit) -> None:
    """g = d f_k / d theta by autograd, one sample at a time, divided by sqrt(m); theta = every parameter
    ('network') or the last layer's weight and bias ('last_layer'). Lambda: 'last_layer', reg I + sum_n
    g_{k_n} g_{k_n}^T as one dense K (m + 1) matrix; 'network', per arm the diagonal reg + sum_{n in N_k}
    g_n^2. Width = beta sqrt(g^T Lambda^-1 g) times the reward scale."""
    phi, _, k, sel = neuralcb_fit
    net, m = sel.net, sel.net.fc1.out_features
    params = list(net.parameters()) if sel.gradient == "network" else [net.out.weight, net.out.bias]

    def grad(x: np.ndarray, arm: int) -> torch.Tensor:
        out = net(torch.from_numpy(sel.standardizer.features(x[None])))[0, arm]
        gs = torch.autograd.grad(out, params)
        return torch.cat([g.flatten() for g in gs]).double() / np.sqrt(m)

    P = sum(t.numel() for t in params)
    if sel.gradient == "network":
        Lambda = [torch.full((P,), 0.5, dtype=torch.float64) for _ in range(3)]
        for n in range(len(phi)):
            Lambda[int(k[n])] += grad(phi[n], int(k[n])) ** 2
    else:
        dense = 0.5 * torch.eye(P, dtype=torch.float64)
        for n in range(len(phi)):
            g = grad(phi[n], int(k[n]))
            dense += torch.outer(g, g)
    probe = np.concatenate([phi[:3], 4.0 * phi[3:6]])
    _, width = sel.scores(probe)
    for b in range(len(probe)):
        for arm in range(3):
            g = grad(probe[b], arm)
            quad = (
                (g**2 / Lambda[arm]).sum() if sel.gradient == "network" else g @ torch.linalg.solve(dense, g)
            )
            brute = 2.0 * torch.sqrt(quad).item() * sel.standardizer.r_scale[arm]
            assert width[b, arm] == pytest.approx(brute, rel=1e-6)


def test_neuralcb_width_shrinks_near_data_and_grows_away(neuralcb_fit) -> None:
    phi, _, _, sel = neuralcb_fit
    widths = [sel.scores(scale * phi[:100])[1].mean(0) for scale in (1.0, 3.0, 10.0)]
    assert (np.diff(np.array(widths), axis=0) > 0).all()
    # More data near the same contexts shrinks the width there (same network).
    phi_s = sel.standardizer.features(phi)
    _, _, k, _ = _linear_rewards(4, N=300)
    more = design_matrices(
        sel.net, np.concatenate([phi_s] * 4), np.concatenate([k] * 4), 3, 0.5, sel.gradient
    )
    denser = NeuraLCB(sel.net, sel.standardizer, more, sel.beta, sel.gradient)
    assert (denser.scores(phi[:100])[1] < sel.scores(phi[:100])[1]).all()


def test_neuralcb_lcb_subtracts_the_width(neuralcb_fit) -> None:
    phi, _, _, sel = neuralcb_fit
    mean, width = sel.scores(phi[:20])
    np.testing.assert_array_equal(choose_expert(sel, "lcb", 1.0, phi[:20]), np.argmax(mean - width, 1))


def test_neuralcb_network_width_is_the_wider_one() -> None:
    """On one network, the hidden layers' gradients (most of the NTK) make the 'network' width several times
    the 'last_layer' one (the finding of the module docstring); the predicted mean is the same."""
    phi, r, k, _ = _linear_rewards(4, N=300)
    p = MLPSelectorParams(hidden=8, epochs=40, batch_size=64, lr=3e-3, neuralcb_gradient="last_layer")
    last = fit_neuralcb(phi, r, k, p, seed=0, standardization=SHARED)
    Lambda = design_matrices(last.net, last.standardizer.features(phi), k, 3, p.neuralcb_reg, "network")
    network = NeuraLCB(last.net, last.standardizer, Lambda, last.beta, "network")
    np.testing.assert_array_equal(network.scores(phi[:50])[0], last.scores(phi[:50])[0])
    ratio = network.scores(phi[:50])[1] / last.scores(phi[:50])[1]
    assert ratio.min() > 1.0 and ratio.mean() > 2.0


def test_neuralcb_rejects_a_lambda_of_the_wrong_shape(neuralcb_fit) -> None:
    _, _, _, sel = neuralcb_fit
    other = "last_layer" if sel.gradient == "network" else "network"
    with pytest.raises(ValueError, match="Lambda must be"):
        NeuraLCB(sel.net, sel.standardizer, sel.Lambda, sel.beta, other)


def test_layer_signals_take_relus_derivative_at_zero_as_zero_like_autograd() -> None:
    """At pre-activations of exactly 0 (zero biases, x = 0) the signals are autograd's bias gradients:
    ReLU'(0) = 0 in both layers."""
    from components.selectors.network import MLPNet, init_network

    net = MLPNet(3, 5, 3)
    init_network(net, torch.Generator().manual_seed(0))
    with torch.no_grad():
        net.fc1.bias.zero_()
        net.fc2.bias[:2] = 0.0  # z1 = 0 everywhere, so h1 = 0 and z2 = b2: two units at exactly 0
    x = torch.zeros(1, 3)
    for arm in range(3):
        (d1, _), (d2, _), (d_out, _) = layer_signals(net, x, torch.tensor([arm]))
        net.zero_grad()
        net(x)[0, arm].backward()
        for delta, layer in ((d1, net.fc1), (d2, net.fc2), (d_out, net.out)):
            torch.testing.assert_close(delta[0], layer.bias.grad.double(), rtol=0, atol=0)
    assert (d1 == 0).all()


def test_network_width_is_accumulated_in_float64() -> None:
    """g^T Lambda^-1 g from the layer signals, summed in float64 by hand, to float64 rounding ('network':
    the layer-by-layer sum is this width's)."""
    phi, r, k, _ = _linear_rewards(4, N=300)
    p = MLPSelectorParams(hidden=8, epochs=40, batch_size=64, lr=3e-3, neuralcb_gradient="network")
    sel = fit_neuralcb(phi, r, k, p, seed=0, standardization=SHARED)
    x = torch.from_numpy(sel.standardizer.features(phi[:7]))
    inverse = [(W.numpy(), b.numpy()) for W, b in _split(1.0 / sel.Lambda, sel.net)]
    quad = np.zeros((7, 3))
    for arm in range(3):
        signals = layer_signals(sel.net, x, torch.full((7,), arm))
        for (delta, a), (W_inv, b_inv) in zip(signals, inverse, strict=True):
            d2, a2 = delta.numpy() ** 2, a.numpy() ** 2
            quad[:, arm] += np.einsum("bo,oi,bi->b", d2, W_inv[arm], a2) + d2 @ b_inv[arm]
    quad /= sel.net.fc1.out_features
    ours = sel._quadratic_form(x, sel.net.hidden_features(x))
    assert ours.dtype == np.float64
    np.testing.assert_allclose(ours, quad, rtol=1e-12, atol=0)


def test_neuralcb_round_trip_keeps_the_gradient_choice(neuralcb_fit) -> None:
    phi, _, _, sel = neuralcb_fit
    back = NeuraLCB.from_state(sel.config(), sel.state_dict())
    assert back.gradient == sel.gradient and back.beta == sel.beta
    for a, b in zip(back.scores(phi[:6]), sel.scores(phi[:6]), strict=True):
        np.testing.assert_array_equal(a, b)


def test_design_matrices_take_float64_features(neuralcb_fit) -> None:
    phi, _, k, sel = neuralcb_fit
    phi_s = sel.standardizer.features(phi)
    single = design_matrices(sel.net, phi_s, k, 3, 0.5, sel.gradient)
    double = design_matrices(sel.net, phi_s.astype(np.float64), k, 3, 0.5, sel.gradient)
    assert double.dtype == torch.float64
    torch.testing.assert_close(double, single, rtol=0, atol=0)


def test_neuralcb_refusals_name_what_is_wrong(neuralcb_fit) -> None:
    phi, _, k, sel = neuralcb_fit
    with pytest.raises(ValueError, match=r"^gradient must be one of \('network', 'last_layer'\), got 'all'$"):
        NeuraLCB(sel.net, sel.standardizer, sel.Lambda, sel.beta, "all")
    with pytest.raises(ValueError, match=r"^gradient must be one of \('network', 'last_layer'\), got 'all'$"):
        design_matrices(sel.net, sel.standardizer.features(phi), k, 3, 0.5, "all")
    K, m = 3, sel.net.fc1.out_features
    P = sum(t.numel() for t in sel.net.parameters())
    want, wrong = ((K, P), (K, P + 1)) if sel.gradient == "network" else ((K, m + 1, m + 1), (K, m, m))
    with pytest.raises(ValueError) as refused:
        NeuraLCB(sel.net, sel.standardizer, torch.ones(wrong, dtype=torch.float64), sel.beta, sel.gradient)
    assert str(refused.value) == f"Lambda must be {want} for gradient {sel.gradient!r}, got {wrong}"
    with pytest.raises(ValueError) as refused:
        _split(torch.ones(K, P - 1), sel.net)
    assert str(refused.value) == f"flat must be (K, P) with P the network's parameter count, got {(K, P - 1)}"


TINY = SelectorParams(
    vbll=VBLLParams(epochs=3, batch_size=64),
    mlp=MLPSelectorParams(hidden=16, epochs=3, batch_size=64, mc_passes=5),
    seed=3,
)


@pytest.mark.parametrize("name", sorted(SELECTORS))
def test_registry_fit_save_load_round_trip_is_exact(name: str, tmp_path) -> None:
    phi, r, k, _ = _linear_rewards(5, N=200, D=6)
    sel = fit_selector(name, phi, r, k, TINY)
    assert isinstance(sel, Selector) and sel.name == name
    save_selector(sel, tmp_path / name)
    back = load_selector(tmp_path / name)
    assert type(back) is type(sel) and back.config() == sel.config()
    a, b = sel.scores(phi[:9]), back.scores(phi[:9])
    np.testing.assert_array_equal(a[0], b[0])
    if a[1] is None:
        assert b[1] is None
    else:
        np.testing.assert_array_equal(a[1], b[1])
    for key, tensor in sel.state_dict().items():
        assert torch.equal(tensor, back.state_dict()[key])


@pytest.mark.parametrize(
    ("name", "vbll_solver", "seeded"),
    [(name, "adam", True) for name in sorted(SELECTORS)] + [("vbll", "closed_form", False)],
)
def test_fits_are_seed_deterministic(name: str, vbll_solver: str, seeded: bool) -> None:
    """Every fit repeats bit for bit; another seed changes every gradient fit, and not the closed-form VBLL
    solver, which has no randomness (``vbll_solver`` is read by VBLL only)."""
    phi, r, k, _ = _linear_rewards(6, N=150, D=4)
    copies = (phi.copy(), r.copy(), k.copy())
    p = TINY.model_copy(update={"vbll": TINY.vbll.model_copy(update={"solver": vbll_solver})})
    a = fit_selector(name, phi, r, k, p).scores(phi[:5])[0]
    b = fit_selector(name, phi, r, k, p).scores(phi[:5])[0]
    c = fit_selector(name, phi, r, k, p.model_copy(update={"seed": 4})).scores(phi[:5])[0]
    np.testing.assert_array_equal(a, b)
    assert np.array_equal(a, c) != seeded
    for original, copy in zip((phi, r, k), copies, strict=True):
        np.testing.assert_array_equal(original, copy)


@pytest.mark.parametrize(
    "name, rule", [("vbll", "lcb"), ("vbll", "ts"), ("mlp", "greedy"), ("neuralcb", "ucb")]
)
def test_choose_expert_returns_one_expert_per_context(name: str, rule: str) -> None:
    phi, r, k, _ = _linear_rewards(7, N=150, D=4)
    sel = fit_selector(name, phi, r, k, TINY)
    choice = choose_expert(sel, rule, 1.0, phi[:11], np.random.default_rng(0))
    assert choice.shape == (11,) and choice.dtype == np.int64 and set(choice) <= {0, 1, 2}


def test_fit_selector_uses_the_standardization_it_is_given_in_place_of_the_params_one() -> None:
    """VBLL-CF passes its own standardization (training.py): every kind must fit with that one."""
    phi, r, k, _ = _linear_rewards(14, N=150, D=4)
    own = StandardizationParams(rewards="per_head", features=False)
    assert own != TINY.standardization
    for name, spec in SELECTORS.items():
        given = fit_selector(name, phi, r, k, TINY, standardization=own).scores(phi[:5])[0]
        direct = spec.fit(phi, r, k, spec.params(TINY), TINY.seed, standardization=own).scores(phi[:5])[0]
        np.testing.assert_array_equal(given, direct)
        default = fit_selector(name, phi, r, k, TINY).scores(phi[:5])[0]
        assert not np.array_equal(given, default), name


@pytest.mark.parametrize("name", sorted(SELECTORS))
def test_fit_selector_passes_the_number_of_experts(name: str) -> None:
    phi, r, k, _ = _linear_rewards(15, N=150, D=4)
    sel = fit_selector(name, phi, r, k % 2, TINY, n_experts=2)
    assert sel.scores(phi[:4])[0].shape == (4, 2)


def test_save_creates_missing_folders_replaces_an_earlier_save_and_writes_readable_json(tmp_path) -> None:
    phi, r, k, _ = _linear_rewards(5, N=200, D=6)
    first = fit_selector("mlp", phi, r, k, TINY)
    second = fit_selector("mlp", phi, r, k, TINY.model_copy(update={"seed": 9}))
    folder = tmp_path / "a" / "b"
    save_selector(first, folder)
    save_selector(second, folder)
    np.testing.assert_array_equal(load_selector(folder).scores(phi[:3])[0], second.scores(phi[:3])[0])
    # Indented, keys sorted: the same selector always writes the same bytes, readable in a diff.
    assert (folder / "config.json").read_text() == (
        '{\n  "d": 6,\n  "hidden": 16,\n  "n_experts": 3,\n  "name": "mlp"\n}'
    )


def test_load_refuses_a_state_file_holding_pickled_objects(tmp_path) -> None:
    """The state is read with weights_only=True: a file with anything but tensors and plain containers is
    refused, not unpickled (the module docstring's contract)."""
    import argparse
    import pickle

    phi, r, k, _ = _linear_rewards(5, N=200, D=6)
    sel = fit_selector("mlp", phi, r, k, TINY)
    save_selector(sel, tmp_path)
    torch.save({**sel.state_dict(), "extra": argparse.Namespace(a=1)}, tmp_path / "state_dict.pt")
    with pytest.raises(pickle.UnpicklingError, match="Weights only load failed"):
        load_selector(tmp_path)


def test_moe_rejects_uncertainty_rules_and_unknown_names_raise() -> None:
    phi, r, k, _ = _linear_rewards(8, N=150, D=4)
    gate = fit_selector("moe", phi, r, k, TINY)
    with pytest.raises(ValueError, match="needs std"):
        choose_expert(gate, "lcb", 1.0, phi[:2])
    with pytest.raises(ValueError, match="unknown selector"):
        fit_selector("ensemble", phi, r, k, TINY)


# Each baseline written out from its parts (network.py's loop and init, base.py's Standardizer, both tested
# on their own): catches a fit that drops the standardization, the seed, the dropout rate or the loss.


def test_masked_mse_by_hand() -> None:
    out = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    r = torch.tensor([0.5, 7.0])
    k = torch.tensor([2, 0])
    assert masked_mse(out, r, k).item() == pytest.approx(((3.0 - 0.5) ** 2 + (4.0 - 7.0) ** 2) / 2)


def _fit_by_hand(phi, r, k, p, seed, standardization, loss, dropout=0.0):
    from components.selectors.base import Standardizer
    from components.selectors.network import MLPNet, init_network, train_network

    phi32 = phi.astype(np.float32)
    std = Standardizer.from_params(phi32, r.astype(np.float64), k, 3, standardization)
    gen = torch.Generator().manual_seed(seed)
    net = MLPNet(phi.shape[1], p.hidden, 3)
    init_network(net, gen)
    train_network(net, std.features(phi32), loss(std), p, gen, dropout)
    return net, std


@pytest.mark.parametrize(
    "standardization", [SHARED, StandardizationParams(rewards="per_head", features=False)]
)
def test_mlp_regression_is_masked_mse_in_standardized_units(standardization) -> None:
    phi, r, k, _ = _linear_rewards(11, N=120, D=3)
    p = MLPSelectorParams(hidden=8, epochs=4, batch_size=32, lr=3e-3, weight_decay=1e-4)

    def loss(std):
        r_s = torch.as_tensor(std.rewards(r, k), dtype=torch.float32)
        return lambda out, idx: masked_mse(out, r_s[idx], torch.as_tensor(k)[idx])

    net, std = _fit_by_hand(phi, r, k, p, 5, standardization, loss)
    reg = fit_mlp_regressor(phi, r, k, p, seed=5, standardization=standardization)
    for a, b in zip(reg.net.parameters(), net.parameters(), strict=True):
        assert torch.equal(a, b)
    for name in ("phi_mean", "phi_scale", "r_mean", "r_scale"):
        np.testing.assert_array_equal(getattr(reg.standardizer, name), getattr(std, name))
    with torch.no_grad():
        mean_s = net(torch.from_numpy(std.features(phi[:6]))).double().numpy()
    mean, width = reg.predict(phi[:6])
    np.testing.assert_allclose(mean, std.r_mean + std.r_scale * mean_s, rtol=1e-12)
    assert mean.dtype == np.float64 and width.dtype == np.float64
    np.testing.assert_array_equal(width, np.zeros((6, 3)))
    assert reg.config() == {"name": "mlp", "d": 3, "hidden": 8, "n_experts": 3}


@pytest.mark.parametrize("features", [True, False])
def test_moe_gate_is_cross_entropy_on_the_generating_expert(features: bool) -> None:
    phi, r, k, _ = _linear_rewards(12, N=120, D=3)
    phi = phi * 3.0 + 1.0
    p = MLPSelectorParams(hidden=8, epochs=4, batch_size=32, lr=3e-3)
    # The gate reads only the features flag: rewards are never standardized (they are not used).
    standardization = StandardizationParams(rewards="per_head", features=features)

    def loss(std):
        return lambda out, idx: torch.nn.functional.cross_entropy(out, torch.as_tensor(k)[idx])

    net, std = _fit_by_hand(phi, r, k, p, 2, StandardizationParams(rewards="none", features=features), loss)
    gate = fit_moe_gate(phi, r, k, p, seed=2, standardization=standardization)
    for a, b in zip(gate.net.parameters(), net.parameters(), strict=True):
        assert torch.equal(a, b)
    np.testing.assert_array_equal(gate.standardizer.r_mean, np.zeros(3))
    np.testing.assert_array_equal(gate.standardizer.r_scale, np.ones(3))
    np.testing.assert_array_equal(gate.standardizer.phi_mean, std.phi_mean)
    assert (gate.standardizer.phi_mean != 0).all() == features
    with torch.no_grad():
        logits = net(torch.from_numpy(std.features(phi[:6]))).double()
    probs, width = gate.predict(phi[:6])
    assert width is None and probs.dtype == np.float64
    np.testing.assert_allclose(probs, torch.softmax(logits, 1).numpy(), rtol=1e-12)
    # The rewards do not enter the fit.
    again = fit_moe_gate(phi, r * 0.0 + 3.0, k, p, seed=2, standardization=standardization)
    np.testing.assert_array_equal(again.predict(phi[:6])[0], probs)


def test_mc_dropout_fit_and_passes_by_hand() -> None:
    phi, r, k, _ = _linear_rewards(13, N=120, D=3)
    p = MLPSelectorParams(hidden=8, epochs=3, batch_size=32, lr=3e-3, dropout=0.3, mc_passes=4)

    def loss(std):
        r_s = torch.as_tensor(std.rewards(r, k), dtype=torch.float32)
        return lambda out, idx: masked_mse(out, r_s[idx], torch.as_tensor(k)[idx])

    net, std = _fit_by_hand(phi, r, k, p, 6, SHARED, loss, dropout=0.3)
    mc = fit_mc_dropout(phi, r, k, p, seed=6, standardization=SHARED)
    for a, b in zip(mc.net.parameters(), net.parameters(), strict=True):
        assert torch.equal(a, b)
    # The T test-time masks come from the seed + 1 stream, one (T, m) table per hidden layer.
    from components.selectors.network import dropout_masks

    masks = dropout_masks(4, 8, 0.3, torch.Generator().manual_seed(7))
    for ours, theirs in zip(mc.masks, masks, strict=True):
        assert torch.equal(ours, theirs)
    assert mc.dropout == 0.3 and mc.mc_passes == 4
    x = torch.from_numpy(std.features(phi[:5]))
    with torch.no_grad():
        passes = np.stack(
            [net(x, (masks[0][t : t + 1], masks[1][t : t + 1])).double().numpy() for t in range(4)]
        )
    mean, width = mc.predict(phi[:5])
    np.testing.assert_allclose(mean, std.r_mean + std.r_scale * passes.mean(0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(width, std.r_scale * passes.std(0, ddof=1), rtol=1e-5, atol=1e-6)
    assert mc.config() == {
        "name": "mc_dropout",
        "d": 3,
        "hidden": 8,
        "n_experts": 3,
        "dropout": 0.3,
        "mc_passes": 4,
    }


def test_mc_dropout_fresh_masks_are_T_per_context_from_the_generator() -> None:
    phi, r, k, _ = _linear_rewards(13, N=120, D=3)
    p = MLPSelectorParams(hidden=8, epochs=2, batch_size=32, dropout=0.3, mc_passes=4)
    mc = fit_mc_dropout(phi, r, k, p, seed=6, standardization=SHARED)
    from components.selectors.network import dropout_masks

    masks = dropout_masks(4 * 5, 8, 0.3, torch.Generator().manual_seed(9))
    x = torch.from_numpy(mc.standardizer.features(phi[:5])).repeat(4, 1)
    with torch.no_grad():
        passes = mc.net(x, masks).double().reshape(4, 5, 3).numpy()
    mean, width = mc.predict(phi[:5], torch.Generator().manual_seed(9))
    s = mc.standardizer
    np.testing.assert_allclose(mean, s.r_mean + s.r_scale * passes.mean(0), rtol=1e-12)
    np.testing.assert_allclose(width, s.r_scale * passes.std(0, ddof=1), rtol=1e-12)


def test_mc_dropout_refuses_no_dropout_and_a_mask_table_of_the_wrong_length() -> None:
    phi, r, k, _ = _linear_rewards(13, N=60, D=3)
    with pytest.raises(ValueError, match=r"^MC dropout needs p.dropout > 0$"):
        fit_mc_dropout(phi, r, k, MLPSelectorParams(hidden=4, dropout=0.0), seed=0, standardization=SHARED)
    mc = fit_mc_dropout(
        phi, r, k, MLPSelectorParams(hidden=4, epochs=1, mc_passes=3), seed=0, standardization=SHARED
    )
    config = {**mc.config(), "mc_passes": 5}
    with pytest.raises(ValueError, match=r"^mask table 0 has 3 passes, config says 5$"):
        type(mc).from_state(config, mc.state_dict())
    # Each hidden layer's table is checked, not only the first.
    short = {**mc.state_dict(), "masks.1": mc.state_dict()["masks.1"][:2]}
    with pytest.raises(ValueError, match=r"^mask table 1 has 2 passes, config says 3$"):
        type(mc).from_state(mc.config(), short)
    state = mc.state_dict()
    state["masks.0"][0, 0] = 123.0
    assert mc.masks[0][0, 0] != 123.0  # the state dict holds copies
