import math

import pytest
import torch
import torch.nn.functional as F

from kstereo.data.render import RenderConfig
from kstereo.data.render.sensor import auto_gain, finish, gaussian_blur, quantise


def _reference_blur(image: torch.Tensor, sigma: float) -> torch.Tensor:
    """The renderer's own separable blur before it moved to kornia (the specification)."""
    radius = max(1, int(math.ceil(3 * sigma)))
    x = torch.arange(-radius, radius + 1, dtype=image.dtype)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = k / k.sum()
    c = image.shape[1]
    image = F.pad(image, (radius, radius, radius, radius), mode="replicate")
    image = F.conv2d(image, k.view(1, 1, 1, -1).repeat(c, 1, 1, 1), groups=c)
    return F.conv2d(image, k.view(1, 1, -1, 1).repeat(c, 1, 1, 1), groups=c)


@pytest.mark.parametrize("sigma", [0.3, 0.5, 0.6, 1.0, 1.5])
@pytest.mark.parametrize("channels", [1, 3])
def test_blur_matches_the_reference(sigma, channels, dtype):
    image = torch.rand(1, channels, 40, 56, dtype=dtype)
    out = gaussian_blur(image, sigma)
    assert out.shape == image.shape and out.dtype == dtype
    torch.testing.assert_close(out, _reference_blur(image, sigma), atol=1e-6, rtol=0)


def test_blur_zero_sigma_is_identity_and_keeps_the_border_flat():
    image = torch.rand(1, 1, 8, 8)
    assert gaussian_blur(image, 0.0) is image
    flat = torch.full((1, 1, 8, 8), 0.25)
    torch.testing.assert_close(gaussian_blur(flat, 1.5), flat)  # replicate border: no dark rim


@pytest.mark.parametrize("bits", [8, 12, 16])
def test_finish_quantises_to_the_bit_depth(bits):
    cfg = RenderConfig(bits=bits, blur_sigma=0.0)
    out = finish(torch.rand(1, 16, 16), cfg, torch.Generator().manual_seed(1))
    levels = 2**bits - 1
    assert out.min() >= 0 and out.max() <= 1
    torch.testing.assert_close(out * levels, (out * levels).round(), atol=1e-3, rtol=0)


def test_finish_is_deterministic_per_generator():
    image = torch.rand(1, 8, 8)
    a = finish(image, RenderConfig(), torch.Generator().manual_seed(3))
    b = finish(image, RenderConfig(), torch.Generator().manual_seed(3))
    assert torch.equal(a, b)


def test_gain_and_gamma():
    image = torch.full((1, 8, 8), 0.2)
    quiet = {"shot_noise": 0.0, "read_noise": 0.0, "blur_sigma": 0.0, "bits": 16}
    g = torch.Generator()
    gained = finish(image, RenderConfig(**quiet, gain=2.0), g)
    torch.testing.assert_close(gained, torch.full_like(image, 0.4), atol=1e-4, rtol=0)
    gamma = finish(image, RenderConfig(**quiet, gamma=2.0), g)
    torch.testing.assert_close(gamma, torch.full_like(image, 0.2**0.5), atol=1e-4, rtol=0)
    noisy = {"shot_noise": 0.0, "read_noise": 0.01, "blur_sigma": 0.0, "bits": 16}
    a = finish(image, RenderConfig(**noisy), torch.Generator().manual_seed(0))
    b = finish(image, RenderConfig(**noisy, gain=3.0), torch.Generator().manual_seed(0))
    assert abs(float(b.std()) / float(a.std()) - 3.0) < 0.05  # the gain amplifies the noise too


def test_auto_gain_and_quantise():
    assert auto_gain(torch.full((1, 2, 2), 0.2), RenderConfig(auto_exposure=0.3, gain=4.0)) == pytest.approx(1.5)
    assert auto_gain(torch.zeros(1, 2, 2), RenderConfig(auto_exposure=0.3, gain=4.0)) == 4.0
    assert torch.equal(quantise(torch.tensor([-1.0, 0.4, 0.6, 2.0]), 1), torch.tensor([0.0, 0.0, 1.0, 1.0]))
