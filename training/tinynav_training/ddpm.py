"""DDPM schedule with diffusers' DDPMScheduler semantics (squaredcos_cap_v2, x0 prediction,
clip_sample, fixed_small variance, "leading" spacing): the twin of src/diffusion/ddpm.rs, written
out so training does not depend on diffusers (tests compare against it)."""
import math

import torch


class DdpmSchedule:
    def __init__(self, train_steps: int = 10, inference_steps: int = 10, clip: float = 1.0):
        if not (0 < inference_steps <= train_steps):
            raise ValueError("need 0 < inference_steps <= train_steps")
        self.train_steps, self.inference_steps, self.clip = train_steps, inference_steps, clip

        def alpha_bar(t):
            return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

        betas = [min(1 - alpha_bar((i + 1) / train_steps) / alpha_bar(i / train_steps), 0.999)
                 for i in range(train_steps)]
        self.betas = torch.tensor(betas, dtype=torch.float32)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)
        ratio = train_steps // inference_steps
        self.timesteps = [i * ratio for i in reversed(range(inference_steps))]
        self.ratio = ratio

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Forward process q(x_t | x0) for integer timesteps t (broadcast over leading dims)."""
        a = self.alphas_cumprod.to(x0.device)[t]
        while a.dim() < x0.dim():
            a = a.unsqueeze(-1)
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def coefficients(self, t: int):
        """(c_x0, c_xt, sigma) of the step from t."""
        ac = self.alphas_cumprod
        a_t = ac[t]
        prev = t - self.ratio
        a_prev = ac[prev] if prev >= 0 else torch.tensor(1.0)
        b_t, b_prev = 1 - a_t, 1 - a_prev
        cur_alpha = a_t / a_prev
        cur_beta = 1 - cur_alpha
        c_x0 = (a_prev.sqrt() * cur_beta) / b_t
        c_xt = cur_alpha.sqrt() * b_prev / b_t
        sigma = (b_prev / b_t * cur_beta).clamp(min=1e-20).sqrt() if t > 0 else torch.tensor(0.0)
        return c_x0, c_xt, sigma

    def step(self, model_x0: torch.Tensor, t: int, x: torch.Tensor, noise: torch.Tensor | None = None):
        c_x0, c_xt, sigma = self.coefficients(t)
        out = c_x0 * model_x0.clamp(-self.clip, self.clip) + c_xt * x
        if t > 0:
            if noise is None:
                noise = torch.randn_like(x)
            out = out + sigma * noise
        return out
