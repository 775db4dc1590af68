"""Layout independence of the inference path: what reaches a GEMM does not depend on the caller's layout.

A row's result must not depend on how it is stored (components/models/batch_invariant.py): MKL runs a
transposed or strided operand by another kernel, whose last bits differ on the AMD EPYC and happen to agree
on the Intel Xeon. Comparing values alone therefore only fails where the BLAS differs; these tests record
the layout of every matrix product and convolution torch dispatches (a `TorchDispatchMode` under
`no_grad`, where `F.linear` and `matmul` are already decomposed into `addmm`, `mm` and `bmm`) and fail on
any CPU when an operand is a strided view, or when the layouts change with the batch size.

Cases:

* each helper of `batch_invariant` (`linear`, `addmm_rows`, `conv2d`, `pad_rows`) given transposed, sliced,
  overlapping and expanded views hands the kernel a contiguous operand, and returns the bits of the
  contiguous input;
* the whole inference path (encoder phi_W, the condition, the U-Net's `bind` and its `eps`) at every
  profile's network size issues the same sequence of GEMM layouts for B = 1, 2 and 5, each operand either
  contiguous or the transpose of a contiguous weight;
* the selectors' boundary (`check_features`) makes any layout of phi row-major, and every selector scores
  an F-ordered or sliced phi with the bits and (for the torch selectors) the kernel layouts of the
  contiguous one; the VBLL heads' numpy matmul is checked by its bits and by `check_features`.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch.utils._python_dispatch import TorchDispatchMode

from components.models import batch_invariant as bi
from components.models.policy import ExpertConditionedPolicy
from components.selectors.base import check_features
from components.selectors.registry import SELECTORS, fit_selector
from components.world.observation import TARGET_FEATURES
from params.profile import load_profile, profile_path
from params.selectors import MLPSelectorParams, SelectorParams, VBLLParams

aten = torch.ops.aten
KERNELS = {
    aten.mm.default: (0, 1),
    aten.addmm.default: (1, 2),
    aten.bmm.default: (0, 1),
    aten.baddbmm.default: (1, 2),
    aten.mv.default: (0, 1),
    aten.addmv.default: (1, 2),
    aten.convolution.default: (0, 1),
}
"""The kernels that sum products (BLAS / oneDNN) -> positions of their matrix operands."""


def layout(t: torch.Tensor) -> str:
    """'C' (contiguous, row-major), 'T' (the transpose of a contiguous matrix) or the strides."""
    if t.is_contiguous():
        return "C"
    if t.ndim >= 2 and t.mT.is_contiguous():
        return "T"
    return f"strided{tuple(t.stride())}"


class GemmLayouts(TorchDispatchMode):
    """Records (kernel, layout of each matrix operand) of every kernel in `KERNELS` dispatched inside it."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[str, tuple[str, ...]]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in KERNELS:
            self.calls.append((func.overloadpacket.__name__, tuple(layout(args[i]) for i in KERNELS[func])))
        return func(*args, **(kwargs or {}))


def recorded(fn, *args) -> tuple[torch.Tensor, list[tuple[str, tuple[str, ...]]]]:
    """fn(*args) under `no_grad` (composite ops decompose before the mode sees them) and its kernels."""
    with torch.no_grad(), GemmLayouts() as rec:
        out = fn(*args)
    return out, rec.calls


def _views(x: torch.Tensor) -> dict[str, torch.Tensor]:
    """The same values of x (M, K) stored in other layouts."""
    M, K = x.shape
    wide = torch.zeros(M, K + 5)
    wide[:, 2 : K + 2] = x
    return {
        "transposed": x.t().contiguous().t(),
        "sliced": wide[:, 2 : K + 2],
        "every_other_row": torch.stack([x, torch.zeros_like(x)], dim=1).reshape(2 * M, K)[::2],
    }


def _cases(rows: int, K: int = 64, expanded: bool = False):
    """x (rows, K) and its views; `expanded`: every row equal, so a stride-0 view holds the same values."""
    g = torch.Generator().manual_seed(rows)
    x = torch.randn(1 if expanded else rows, K, generator=g)
    if expanded:
        row = x
        x = row.expand(rows, K).contiguous()
        return x, {**_views(x), "expanded": row.expand(rows, K)}
    return x, _views(x)


@pytest.mark.parametrize("expanded", [False, True])
@pytest.mark.parametrize("rows", [1, 5, 16, 40])
def test_linear_hands_the_gemm_a_row_major_input_and_returns_its_bits(rows, expanded):
    x, views = _cases(rows, expanded=expanded)
    g = torch.Generator().manual_seed(7)
    w, b = torch.randn(9, x.shape[1], generator=g), torch.randn(9, generator=g)
    want, _ = recorded(bi.linear, x, w, b)
    for name, v in views.items():
        torch.testing.assert_close(v, x, rtol=0, atol=0)
        got, calls = recorded(bi.linear, v, w, b)
        assert [c[1][0] for c in calls] == ["C"], f"{name}: {calls}"
        assert torch.equal(got, want), name
    # The (B, T, C) transposed view of a (B, C, T) tensor: the U-Net's last 1x1 convolution.
    xt = torch.randn(1, 64, rows, generator=g).transpose(1, 2)
    got, calls = recorded(bi.linear, xt, w, b)
    assert [c[1][0] for c in calls] == ["C"], calls
    assert torch.equal(got, bi.linear(xt.contiguous(), w, b))
    # A weight stored transposed reaches the kernel in the one layout of a contiguous weight.
    _, calls_w = recorded(bi.linear, x, w.t().contiguous().t(), b)
    _, calls_c = recorded(bi.linear, x, w, b)
    assert calls_w == calls_c


@pytest.mark.parametrize("expanded", [False, True])
@pytest.mark.parametrize("rows", [1, 5, 16, 40])
def test_addmm_rows_hands_the_gemm_a_row_major_input_and_returns_its_bits(rows, expanded):
    x, views = _cases(rows, expanded=expanded)
    g = torch.Generator().manual_seed(8)
    w_t = torch.randn(x.shape[1], 11, generator=g)
    bias = torch.randn(rows, 11, generator=g)
    want, _ = recorded(bi.addmm_rows, bias, x, w_t)
    for name, v in views.items():
        got, calls = recorded(bi.addmm_rows, bias.t().contiguous().t(), v, w_t.t().contiguous().t())
        assert [c[1] for c in calls] == [("C", "C")], f"{name}: {calls}"
        assert torch.equal(got, want), name


@pytest.mark.parametrize("batch", [1, 3])
def test_conv2d_hands_the_kernel_a_contiguous_input_and_returns_its_bits(batch):
    g = torch.Generator().manual_seed(batch)
    conv = torch.nn.Conv2d(8, 6, 3, stride=2, padding=1)
    x = torch.randn(batch, 8, 12, 12, generator=g)
    views = {
        "channels_last": x.contiguous(memory_format=torch.channels_last),
        "sliced": torch.cat([x, x], dim=1)[:, :8],
        "spatially_transposed": x.transpose(2, 3).contiguous().transpose(2, 3),
    }
    want, _ = recorded(bi.conv2d, conv, x)
    for name, v in views.items():
        got, calls = recorded(bi.conv2d, conv, v)
        assert [c[1][0] for c in calls] == ["C"], f"{name}: {calls}"
        assert torch.equal(got, want), name


def test_numpy_pad_rows_is_row_major_for_every_layout():
    x = np.arange(40 * 6, dtype=np.float32).reshape(40, 6)
    for rows in (5, 16, 40):
        views = (np.asfortranarray(x[:rows]), x[:rows, ::-1][:, ::-1], np.repeat(x[:rows], 2, axis=1)[:, ::2])
        for v in views:
            got = bi.pad_rows(v)
            assert got.flags.c_contiguous
            np.testing.assert_array_equal(got[:rows], x[:rows])
            assert got.shape[0] == max(rows, bi.MIN_GEMM_ROWS)


@pytest.fixture(scope="module", params=["smoke", "paper", "paper-exact-attention"])
def policy(request):
    profile = load_profile(profile_path(request.param.removesuffix("-exact-attention")))
    models = profile.models
    if request.param.endswith("exact-attention"):
        models = models.model_copy(
            update={"encoder": models.encoder.model_copy(update={"attention": "exact"})}
        )
    S, J = profile.world.observation.map_px, profile.world.targets.n_max
    pol = ExpertConditionedPolicy(
        models, profile.horizons, profile.world.robot, S, J, TARGET_FEATURES, torch.Generator().manual_seed(3)
    )
    return pol.eval()


def _inference_path(policy, B: int):
    g = torch.Generator().manual_seed(0)
    enc = policy.encoder
    m = (torch.rand(B, enc.T_obs, 4, enc.S, enc.S, generator=g) > 0.5).float()
    targets = torch.randn(B, enc.T_obs, enc.J, enc.F, generator=g)
    mask = torch.rand(B, enc.T_obs, enc.J, generator=g) > 0.3
    k = torch.arange(B) % 3 if policy.conditioned else None
    a = torch.randn(B, policy.T_pred, 2, generator=g)
    i = torch.arange(B) * 3

    def run():
        phi = enc(m, targets, mask)
        return policy.unet.bind(policy.condition(phi, k))(a, i)

    return recorded(run)


def test_inference_path_gemm_layouts_do_not_depend_on_the_batch(policy):
    calls = {B: _inference_path(policy, B)[1] for B in (1, 2, 5)}
    assert calls[1], "no kernel was recorded: the recorder sees nothing"
    strided = [c for c in calls[1] + calls[5] if any(lay not in ("C", "T") for lay in c[1])]
    assert not strided, f"strided operands reach a kernel: {strided}"
    for B in (2, 5):
        diff = [(n, c1, cB) for n, (c1, cB) in enumerate(zip(calls[1], calls[B], strict=True)) if c1 != cB]
        assert not diff, f"layouts differ between B = 1 and B = {B}: {diff}"


FAST = SelectorParams(
    vbll=VBLLParams(epochs=20, batch_size=128),
    mlp=MLPSelectorParams(hidden=16, epochs=20, batch_size=64, lr=3e-3, mc_passes=10),
)


def test_check_features_makes_every_layout_row_major():
    phi = np.arange(20 * 6, dtype=np.float32).reshape(20, 6)
    for v in (np.asfortranarray(phi), np.hstack([phi, phi])[:, :6], phi.astype(np.float64).T.copy().T):
        got = check_features(v, 6)
        assert got.flags.c_contiguous and got.dtype == np.float32
        np.testing.assert_array_equal(got, phi)
    assert check_features(torch.from_numpy(phi).t().contiguous().t(), 6).flags.c_contiguous


@pytest.mark.parametrize("name", sorted(SELECTORS))
def test_every_selector_scores_any_layout_of_phi_with_the_same_bits(name):
    rng = np.random.default_rng(4)
    phi = rng.normal(size=(240, 6)).astype(np.float32)
    k = rng.integers(0, 3, size=240)
    r = (phi[:, 0] * (k - 1) + 0.1 * rng.normal(size=240)).astype(np.float32)
    torch.manual_seed(0)
    selector = fit_selector(name, phi, r, k, FAST)
    test = rng.normal(size=(32, 6)).astype(np.float32)
    (mean, std), want_calls = recorded(selector.scores, test)
    for v in (np.asfortranarray(test), np.hstack([test, test])[:, :6], test[::-1][::-1]):
        (got_mean, got_std), calls = recorded(selector.scores, v)
        assert calls == want_calls and all(lay in ("C", "T") for c in calls for lay in c[1]), calls
        np.testing.assert_array_equal(got_mean, mean)
        if std is None:
            assert got_std is None
        else:
            np.testing.assert_array_equal(got_std, std)


def test_the_recorder_sees_a_transposed_gemm_input():
    """The recorder itself can fail: a plain F.linear of a transposed view reaches addmm strided."""
    x = torch.randn(20, 8).t().contiguous().t()
    _, calls = recorded(F.linear, x, torch.randn(3, 8))
    assert calls == [("addmm", ("T", "T"))] or calls == [("mm", ("T", "T"))], calls
