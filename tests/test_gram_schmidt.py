"""Batched Gram-Schmidt: orthonormality, agreement with QR, order, degenerate inputs, gradients."""

from __future__ import annotations

import pytest
import torch

from rllib_moore.modules.gram_schmidt import gram_schmidt

# (B, k, d): one vector, k << d, k = d, and the MOORE sizes (k experts of 1024 / 400 outputs).
SHAPES = [(4, 1, 5), (8, 3, 16), (5, 8, 8), (3, 16, 16), (4, 4, 1024), (2, 10, 400), (1, 2, 2)]


def _randn(shape, dtype, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=torch.float64).to(dtype)


def _gram_error(v: torch.Tensor) -> float:
    k = v.shape[1]
    eye = torch.eye(k, dtype=v.dtype).expand(v.shape[0], k, k)
    return (v @ v.transpose(1, 2) - eye).abs().max().item()


@pytest.mark.parametrize("shape", SHAPES)
def test_orthonormal_float64(shape):
    u = _randn(shape, torch.float64)
    v = gram_schmidt(u)
    assert v.shape == u.shape and v.dtype == torch.float64
    assert _gram_error(v) < 1e-10


@pytest.mark.parametrize("shape", SHAPES)
def test_orthonormal_float32(shape):
    _, k, d = shape
    u = _randn(shape, torch.float32)
    v = gram_schmidt(u)
    assert v.shape == u.shape and v.dtype == torch.float32
    # Classical Gram-Schmidt loses some orthogonality in float32 when k = d (random square
    # matrices are less well conditioned); with k << d (the MOORE case) it is at rounding level.
    tol = 5e-3 if k == d and k > 2 else 1e-5
    assert _gram_error(v) < tol


@pytest.mark.parametrize("shape", SHAPES)
def test_rows_span_the_same_spaces_as_inputs(shape):
    """v_i lies in span(u_1..u_i): the Gram-Schmidt (triangular) structure, float64."""
    u = _randn(shape, torch.float64, seed=1)
    v = gram_schmidt(u)
    b, k, d = shape
    for i in range(k):
        # Coefficients of v_i in the basis u_1..u_i (least squares), residual must vanish.
        a = u[:, : i + 1].transpose(1, 2)  # [B, d, i+1]
        coef = torch.linalg.lstsq(a, v[:, i].unsqueeze(-1)).solution
        assert torch.allclose(a @ coef, v[:, i].unsqueeze(-1), atol=1e-9)


@pytest.mark.parametrize("shape", SHAPES)
def test_matches_qr_up_to_sign(shape):
    u = _randn(shape, torch.float64, seed=2)
    v = gram_schmidt(u)
    for b in range(shape[0]):
        q, r = torch.linalg.qr(u[b].T)  # q: [d, k], columns = orthonormalised u_1..u_k
        assert q.shape == (shape[2], shape[1])
        for i in range(shape[1]):
            col, row = q[:, i], v[b, i]
            sign = torch.sign(torch.dot(col, row))
            assert sign != 0
            torch.testing.assert_close(row, sign * col, atol=1e-9, rtol=0)
        # Gram-Schmidt keeps the triangle's diagonal positive: <v_i, u_i> = ||residual_i|| > 0.
        assert (torch.linalg.vecdot(v[b], u[b]) > 0).all()


def test_expert_one_first():
    u = _randn((6, 4, 32), torch.float64, seed=3) * torch.tensor([5.0, 0.1, 2.0, 7.0], dtype=torch.float64)[:, None]
    v = gram_schmidt(u)
    expected = u[:, 0] / u[:, 0].norm(dim=-1, keepdim=True)
    torch.testing.assert_close(v[:, 0], expected, atol=1e-12, rtol=0)
    # Reordering the experts changes the result: the order is part of the definition.
    v_rev = gram_schmidt(u.flip(1))
    torch.testing.assert_close(v_rev[:, 0], u[:, -1] / u[:, -1].norm(dim=-1, keepdim=True), atol=1e-12, rtol=0)
    assert not torch.allclose(v_rev[:, 0], v[:, 0])


def test_scale_invariance():
    """Scaling an expert output by a positive factor does not change the basis."""
    u = _randn((3, 3, 20), torch.float64, seed=4)
    scale = torch.tensor([3.0, 0.01, 250.0], dtype=torch.float64)[None, :, None]
    torch.testing.assert_close(gram_schmidt(u * scale), gram_schmidt(u), atol=1e-10, rtol=0)


def _degenerate_inputs(dtype):
    base = _randn((4, 4, 16), dtype, seed=5)
    dependent = base.clone()
    dependent[:, 1] = 3 * dependent[:, 0]  # u_2 = 3 u_1
    zero_expert = base.clone()
    zero_expert[:, 2] = 0.0  # u_3 = 0
    zero_first = base.clone()
    zero_first[:, 0] = 0.0  # u_1 = 0
    all_zero = torch.zeros_like(base)
    return {"dependent": dependent, "zero_expert": zero_expert, "zero_first": zero_first, "all_zero": all_zero}


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("case", ["dependent", "zero_expert", "zero_first", "all_zero"])
def test_degenerate_inputs_finite_values_and_gradients(case, dtype):
    u = _degenerate_inputs(dtype)[case].clone().requires_grad_(True)
    v = gram_schmidt(u)
    assert torch.isfinite(v).all(), f"{case}: non-finite output"
    weights = _randn(v.shape, dtype, seed=6)
    (v * weights).sum().backward()
    assert u.grad is not None
    assert torch.isfinite(u.grad).all(), f"{case}: non-finite gradient"


def test_degenerate_inputs_keep_the_good_vectors():
    cases = _degenerate_inputs(torch.float64)
    # A zero expert output stays exactly zero; the other vectors stay orthonormal.
    v = gram_schmidt(cases["zero_expert"])
    assert (v[:, 2] == 0).all()
    others = v[:, [0, 1, 3]]
    assert _gram_error(others) < 1e-10
    # u_1 = 0: v_1 = 0, and the rest is Gram-Schmidt of u_2.. alone.
    v = gram_schmidt(cases["zero_first"])
    assert (v[:, 0] == 0).all()
    torch.testing.assert_close(v[:, 1:], gram_schmidt(cases["zero_first"][:, 1:]), atol=1e-12, rtol=0)
    # u_2 = 3 u_1: v_1 is unchanged, v_2 is (numerically) zero, v_3, v_4 orthonormal to v_1.
    dep = cases["dependent"]
    v = gram_schmidt(dep)
    torch.testing.assert_close(v[:, 0], dep[:, 0] / dep[:, 0].norm(dim=-1, keepdim=True), atol=1e-12, rtol=0)
    assert v[:, 1].norm(dim=-1).max() < 1e-6
    assert _gram_error(v[:, [0, 2, 3]]) < 1e-10
    # All zero in, all zero out.
    assert (gram_schmidt(cases["all_zero"]) == 0).all()


def test_gradcheck():
    u = _randn((2, 3, 5), torch.float64, seed=7).requires_grad_(True)
    assert torch.autograd.gradcheck(gram_schmidt, (u,), eps=1e-6, atol=1e-5)


def test_gradcheck_square():
    u = (_randn((2, 3, 3), torch.float64, seed=8) + 2 * torch.eye(3, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(gram_schmidt, (u,), eps=1e-6, atol=1e-5)


def test_does_not_modify_input():
    u = _randn((3, 4, 8), torch.float32, seed=9)
    before = u.clone()
    gram_schmidt(u)
    assert torch.equal(u, before)
