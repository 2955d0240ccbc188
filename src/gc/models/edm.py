"""EDM preconditioning with ``sigma_data = 1`` in the v-prediction form of SVD's scheduler, and its Euler sampler.

SVD's ``EulerDiscreteScheduler`` (v_prediction, continuous timesteps, Karras sigmas in [0.002, 700]) is EDM
(Karras et al. 2022) with ``sigma_data = 1``::

    c_in    = 1 / sqrt(sigma^2 + 1)        (scheduler.scale_model_input)
    c_skip  = 1 / (sigma^2 + 1)
    c_out   = -sigma / sqrt(sigma^2 + 1)
    c_noise = 0.25 * ln(sigma)             (the UNet's timestep)
    D(x; sigma) = c_skip * x + c_out * F(c_in * x; c_noise)

The deterministic variant feeds the prior latent in place of the noisy latent (not c_in-scaled) at
``timestep = 1.6378`` (the released literal, c_noise(700) rounded) and reads ``D = -F`` (the ``sigma -> inf``
limit: c_skip -> 0, c_out -> -1).
Plain torch; no Lightning, no diffusers scheduler needed at run time (the tests compare against it).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

__all__ = [
    "DETERM_SIGMA",
    "DETERM_TIMESTEP",
    "EDMDenoiser",
    "SVD_RHO",
    "SVD_SIGMA_MAX",
    "SVD_SIGMA_MIN",
    "SVD_XT_SCHEDULER_CONFIG",
    "c_in",
    "c_noise",
    "c_out",
    "c_skip",
    "euler_sample",
    "init_noise_sigma",
    "karras_sigmas",
]

SVD_SIGMA_MIN = 0.002
SVD_SIGMA_MAX = 700.0
SVD_RHO = 7.0
DETERM_SIGMA = SVD_SIGMA_MAX
# stabilityai/stable-video-diffusion-img2vid-xt scheduler/scheduler_config.json (diffusers EulerDiscreteScheduler).
SVD_XT_SCHEDULER_CONFIG = {
    "beta_end": 0.012,
    "beta_schedule": "scaled_linear",
    "beta_start": 0.00085,
    "interpolation_type": "linear",
    "num_train_timesteps": 1000,
    "prediction_type": "v_prediction",
    "sigma_max": SVD_SIGMA_MAX,
    "sigma_min": SVD_SIGMA_MIN,
    "steps_offset": 1,
    "timestep_spacing": "leading",
    "timestep_type": "continuous",
    "trained_betas": None,
    "use_karras_sigmas": True,
}
# The released deterministic timestep, the literal 1.6378 of determ_ppl.py (= c_noise(700) = 1.63777 rounded).
DETERM_TIMESTEP = 1.6378


def _sigma(sigma: torch.Tensor | float) -> torch.Tensor:
    return sigma if torch.is_tensor(sigma) else torch.tensor(float(sigma), dtype=torch.float64)


def c_in(sigma: torch.Tensor | float) -> torch.Tensor:
    """Input scaling ``1 / sqrt(sigma^2 + 1)`` (same shape as ``sigma``)."""
    s = _sigma(sigma)
    return 1.0 / torch.sqrt(s**2 + 1.0)


def c_skip(sigma: torch.Tensor | float) -> torch.Tensor:
    """Skip scaling ``1 / (sigma^2 + 1)``."""
    s = _sigma(sigma)
    return 1.0 / (s**2 + 1.0)


def c_out(sigma: torch.Tensor | float) -> torch.Tensor:
    """Output scaling ``-sigma / sqrt(sigma^2 + 1)`` (v-prediction sign)."""
    s = _sigma(sigma)
    return -s / torch.sqrt(s**2 + 1.0)


def c_noise(sigma: torch.Tensor | float) -> torch.Tensor:
    """UNet timestep ``0.25 * ln(sigma)``."""
    return 0.25 * torch.log(_sigma(sigma))


def karras_sigmas(
    num_steps: int,
    sigma_min: float = SVD_SIGMA_MIN,
    sigma_max: float = SVD_SIGMA_MAX,
    rho: float = SVD_RHO,
    append_zero: bool = True,
    device=None,
) -> torch.Tensor:
    """Karras et al. noise levels ``[num_steps (+1)]``, float32, decreasing, with a final 0 (SVD-xt's schedule).

    Computed in float64 and rounded to float32 as diffusers does: 5 steps give
    ``[700, 134.85, 15.59, 0.678, 0.002, 0]``.
    """
    if num_steps < 1:
        raise ValueError(f"karras_sigmas: num_steps must be >= 1, got {num_steps}")
    ramp = torch.linspace(0.0, 1.0, num_steps, dtype=torch.float64)
    lo, hi = sigma_min ** (1.0 / rho), sigma_max ** (1.0 / rho)
    sigmas = (hi + ramp * (lo - hi)) ** rho  # [num_steps]
    if append_zero:
        sigmas = torch.cat([sigmas, sigmas.new_zeros(1)])  # [num_steps + 1]
    return sigmas.to(device=device, dtype=torch.float32)


def init_noise_sigma(sigma_max: float = SVD_SIGMA_MAX) -> float:
    """Std of the initial noise, ``sqrt(sigma_max^2 + 1)`` (diffusers' value for SVD's "leading" spacing)."""
    return math.sqrt(sigma_max**2 + 1.0)


def _bcast(v: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``[B]`` or scalar -> ``[B, 1, ...]`` broadcastable against ``x [B, ...]``, in ``x``'s dtype."""
    v = v.to(device=x.device, dtype=x.dtype)
    return v.reshape(v.shape + (1,) * (x.dim() - v.dim())) if v.dim() else v


class EDMDenoiser(nn.Module):
    """``D(x; sigma, cond) = c_skip x + c_out F([c_in x, cond]; c_noise)`` around a UNet ``F``.

    ``net(sample [B, T, C, h, w], timestep [B], encoder_hidden_states, added_time_ids)`` returns ``[B, T, 4, h, w]``
    (a diffusers-style output with ``.sample`` or a tuple is accepted). ``cond`` is the channel-concatenated
    conditioning ``[B, T, Cc, h, w]`` placed after the scaled noisy latent (video latent, then prior latent).
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def model_output(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor,
        encoder_hidden_states: torch.Tensor,
        added_time_ids: torch.Tensor,
    ) -> torch.Tensor:
        """Raw ``F(sample; timestep)`` ``[B, T, 4, h, w]``."""
        out = self.net(sample, timestep, encoder_hidden_states=encoder_hidden_states, added_time_ids=added_time_ids,
                       return_dict=False)
        return out[0] if isinstance(out, (tuple, list)) else out

    def forward(
        self,
        x: torch.Tensor,
        sigma: torch.Tensor,
        cond: torch.Tensor | None,
        encoder_hidden_states: torch.Tensor,
        added_time_ids: torch.Tensor,
    ) -> torch.Tensor:
        """Denoised latent ``[B, T, 4, h, w]`` from noisy ``x [B, T, 4, h, w]`` at ``sigma [B]``."""
        sigma = sigma.reshape(-1).expand(x.shape[0]) if sigma.numel() == 1 else sigma
        s = sigma.to(torch.float32)
        inp = x * _bcast(c_in(s), x)  # [B, T, 4, h, w]
        if cond is not None:
            inp = torch.cat([inp, cond.to(x.dtype)], dim=2)  # [B, T, 4 + Cc, h, w]
        F = self.model_output(inp, c_noise(s).to(x.device), encoder_hidden_states, added_time_ids)
        return _bcast(c_skip(s), x) * x + _bcast(c_out(s), x) * F.to(x.dtype)

    def deterministic(
        self,
        prior_latent: torch.Tensor,
        video_latent: torch.Tensor,
        encoder_hidden_states: torch.Tensor,
        added_time_ids: torch.Tensor,
    ) -> torch.Tensor:
        """One-shot prediction ``-F(cat[prior_latent, video_latent]; 1.6378)`` ``[B, T, 4, h, w]``."""
        inp = torch.cat([prior_latent, video_latent.to(prior_latent.dtype)], dim=2)  # [B, T, 8, h, w]
        t = torch.full((inp.shape[0],), DETERM_TIMESTEP, device=inp.device, dtype=torch.float32)  # [B]
        return -self.model_output(inp, t, encoder_hidden_states, added_time_ids)


@torch.no_grad()
def euler_sample(
    denoise: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    shape: tuple[int, ...],
    num_steps: int = 5,
    sigmas: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    noise: torch.Tensor | None = None,
    device=None,
    dtype=torch.float32,
) -> torch.Tensor:
    """Deterministic Euler ODE sampling (no churn), the update of diffusers' ``EulerDiscreteScheduler.step``.

    ``denoise(x [B, ...], sigma [B]) -> D(x; sigma)``; starts from ``noise * sqrt(sigma_max^2 + 1)`` (``noise``
    standard normal of ``shape``, drawn from ``generator`` if not given) and takes
    ``x <- x + (x - D) / sigma_i * (sigma_{i+1} - sigma_i)`` over :func:`karras_sigmas` (or ``sigmas``, ending in 0).
    Returns the final sample ``shape``.
    """
    sigmas = karras_sigmas(num_steps, device=device) if sigmas is None else sigmas.to(device=device, dtype=torch.float32)
    if noise is None:
        gen_device = generator.device if generator is not None else device
        noise = torch.randn(shape, generator=generator, device=gen_device, dtype=torch.float32).to(device)
    x = noise.to(device=device, dtype=torch.float32) * init_noise_sigma(float(sigmas[0]))
    for i in range(len(sigmas) - 1):
        s, s_next = sigmas[i], sigmas[i + 1]
        denoised = denoise(x.to(dtype), s.expand(x.shape[0])).to(torch.float32)
        x = x + (x - denoised) / s * (s_next - s)
    return x.to(dtype)
