from __future__ import annotations

import pytest
import torch

from capture2mesh.neural import repeatable


def _on_threads(count: int, function, *args):
    threads = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        return function(*args)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("count", [0, 1, 4096, 4097, 100_003])
def test_the_fixed_order_mean_is_the_mean_and_its_gradient_is_one_over_n(count):
    values = torch.randn(count, generator=torch.Generator().manual_seed(count)).requires_grad_(True)
    mean = repeatable.fixed_order_mean(values)
    expected = values.double().mean().float() if count else torch.tensor(0.0)
    torch.testing.assert_close(mean.detach(), expected, atol=1e-6, rtol=1e-5)
    if count:
        mean.backward()
        torch.testing.assert_close(values.grad, torch.full((count,), 1 / count))


def test_the_repeatable_ops_give_torchs_values_and_gradients_and_the_same_bits_on_one_and_two_threads():
    x = torch.cat([torch.randn(150_001, generator=torch.Generator().manual_seed(0)) * 8,
                   torch.tensor([-1e4, -80.0, -30.0, 0.0, 30.0, 80.0, 1e4])])
    for mine, theirs in ((repeatable.sigmoid, torch.sigmoid),
                         (lambda v: repeatable.softplus(v, 100.0), lambda v: torch.nn.functional.softplus(v, 100.0)),
                         (repeatable.fixed_order_mean, torch.mean)):
        ours, reference = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
        mine(ours).sum().backward()
        theirs(reference).sum().backward()
        torch.testing.assert_close(mine(x), theirs(x), atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(ours.grad, reference.grad, atol=1e-6, rtol=1e-4)
        assert torch.isfinite(ours.grad).all()
        assert torch.equal(_on_threads(1, mine, x), _on_threads(2, mine, x))
