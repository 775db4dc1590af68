"""Tests of components/selectors/network.py: the shared MLP, its seeded init against PyTorch's own default
init, the dropout masks, and the training loop against plain Adam steps written out here."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from components.selectors.network import MLPNet, dropout_masks, init_network, train_network
from params.selectors import MLPSelectorParams


def test_forward_is_the_documented_layer_stack() -> None:
    torch.manual_seed(0)
    net = MLPNet(3, 5, 2)
    x = torch.randn(4, 3)
    h1 = torch.relu(x @ net.fc1.weight.T + net.fc1.bias)
    masks = (torch.rand(4, 5), torch.rand(1, 5))
    h2 = torch.relu((h1 * masks[0]) @ net.fc2.weight.T + net.fc2.bias) * masks[1]
    torch.testing.assert_close(net(x, masks), h2 @ net.out.weight.T + net.out.bias, rtol=0, atol=1e-6)
    plain = torch.relu(torch.relu(x @ net.fc1.weight.T + net.fc1.bias) @ net.fc2.weight.T + net.fc2.bias)
    torch.testing.assert_close(net.hidden_features(x), plain, rtol=0, atol=1e-6)
    shapes = (net.fc1.in_features, net.fc1.out_features, net.fc2.out_features, net.out.out_features)
    assert shapes == (3, 5, 5, 2)


def test_init_equals_pytorchs_default_linear_init_from_the_same_seed() -> None:
    """nn.Linear's reset_parameters draws kaiming_uniform(a = sqrt 5) weights then U(+-1/sqrt(fan_in)) biases,
    layer by layer, from the global generator; init_network must draw exactly that from its own."""
    torch.manual_seed(7)
    reference = MLPNet(6, 9, 3)
    net = MLPNet(6, 9, 3)
    init_network(net, torch.Generator().manual_seed(7))
    theirs = reference.state_dict()
    for name, ours in net.state_dict().items():
        torch.testing.assert_close(ours, theirs[name], rtol=0, atol=0, msg=name)


def test_init_reads_only_its_generator() -> None:
    a, b = MLPNet(4, 8, 3), MLPNet(4, 8, 3)
    torch.manual_seed(1)
    init_network(a, torch.Generator().manual_seed(2))
    torch.manual_seed(3)
    init_network(b, torch.Generator().manual_seed(2))
    for x, y in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(x, y)


@pytest.mark.parametrize("rate", [0.1, 0.5])
def test_dropout_masks_are_inverted_bernoulli(rate: float) -> None:
    masks = dropout_masks(4000, 16, rate, torch.Generator().manual_seed(0))
    assert len(masks) == 2
    keep = 1.0 - rate
    for mask in masks:
        assert mask.shape == (4000, 16) and mask.dtype == torch.float32
        values = torch.unique(mask)
        assert values.tolist()[0] == 0.0 and len(values) == 2
        assert values[1].item() == pytest.approx(1.0 / keep, rel=1e-6)
        assert (mask == 0).float().mean().item() == pytest.approx(rate, abs=0.01)
        assert mask.mean().item() == pytest.approx(1.0, abs=0.03)  # inverted: expectation 1
    assert not torch.equal(masks[0], masks[1])
    # Exactly two Bernoulli tables drawn from the generator, in order.
    gen = torch.Generator().manual_seed(0)
    first = torch.bernoulli(torch.full((4000, 16), keep), generator=gen) / keep
    assert torch.equal(first, masks[0])


def _problem(N: int = 40, D: int = 3, K: int = 2):
    rng = np.random.default_rng(0)
    phi = rng.normal(size=(N, D)).astype(np.float32)
    target = torch.as_tensor(rng.normal(size=(N, K)), dtype=torch.float32)
    return phi, target


def test_training_is_adam_on_seeded_minibatches_and_returns_the_last_epochs_mean_loss() -> None:
    """The loop written out: per epoch a randperm from the generator, batches in that order, Adam with the
    params' lr and weight decay; the return value is the sample-weighted mean loss of the last epoch."""
    phi, target = _problem()
    p = MLPSelectorParams(hidden=6, epochs=3, batch_size=16, lr=1e-2, weight_decay=1e-3)

    def loss_fn(out, idx):
        return ((out - target[idx]) ** 2).mean()

    net = MLPNet(3, 6, 2)
    init_network(net, torch.Generator().manual_seed(1))
    ref = MLPNet(3, 6, 2)
    ref.load_state_dict(net.state_dict())
    last = train_network(net, phi, loss_fn, p, torch.Generator().manual_seed(5))

    x = torch.as_tensor(phi)
    gen = torch.Generator().manual_seed(5)
    opt = torch.optim.Adam(ref.parameters(), lr=1e-2, weight_decay=1e-3)
    for _ in range(3):
        order = torch.randperm(40, generator=gen)
        losses = []
        for start in (0, 16, 32):
            idx = order[start : start + 16]
            loss = loss_fn(ref(x[idx]), idx)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item() * len(idx))
    for ours, theirs in zip(net.parameters(), ref.parameters(), strict=True):
        assert torch.equal(ours, theirs)
    assert last == pytest.approx(sum(losses) / 40, rel=1e-12)
    assert not net.training


def test_training_with_dropout_draws_masks_from_the_generator() -> None:
    phi, target = _problem()
    p = MLPSelectorParams(hidden=6, epochs=2, batch_size=40, lr=1e-2)
    seen = []

    def loss_fn(out, idx):
        seen.append(out.detach().clone())
        return ((out - target[idx]) ** 2).mean()

    net = MLPNet(3, 6, 2)
    init_network(net, torch.Generator().manual_seed(1))
    start = {n: t.clone() for n, t in net.state_dict().items()}
    train_network(net, phi, loss_fn, p, torch.Generator().manual_seed(5), dropout=0.5)
    # The first batch's outputs are the net at its init with the first two masks after the first randperm.
    gen = torch.Generator().manual_seed(5)
    order = torch.randperm(40, generator=gen)
    masks = dropout_masks(40, 6, 0.5, gen)
    ref = MLPNet(3, 6, 2)
    ref.load_state_dict(start)
    torch.testing.assert_close(seen[0], ref(torch.as_tensor(phi)[order], masks), rtol=0, atol=1e-6)
    assert len(seen) == 2


def test_full_batch_when_the_batch_exceeds_the_data() -> None:
    phi, target = _problem(N=10)
    sizes = []

    def loss_fn(out, idx):
        sizes.append(len(idx))
        return ((out - target[idx]) ** 2).mean()

    net = MLPNet(3, 4, 2)
    train_network(net, phi, loss_fn, MLPSelectorParams(hidden=4, epochs=2, batch_size=64), torch.Generator())
    assert sizes == [10, 10]


def test_non_finite_loss_is_refused() -> None:
    phi, _ = _problem()
    net = MLPNet(3, 4, 2)
    p = MLPSelectorParams(hidden=4)
    with pytest.raises(ValueError, match=r"^non-finite selector loss nan$"):
        train_network(net, phi, lambda out, idx: out.sum() * float("nan"), p, torch.Generator())


def test_float64_features_train_the_float32_network() -> None:
    phi, target = _problem()
    p = MLPSelectorParams(hidden=4, epochs=2, batch_size=16)
    nets = [MLPNet(3, 4, 2), MLPNet(3, 4, 2)]
    for net, features in zip(nets, (phi, phi.astype(np.float64)), strict=True):
        init_network(net, torch.Generator().manual_seed(0))
        train_network(net, features, lambda out, idx: ((out - target[idx]) ** 2).mean(), p, torch.Generator())
    for a, b in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        assert a.dtype == torch.float32 and torch.equal(a, b)
