"""The VAE-GAN step (Larsen et al.), one function for the VAE-GAN stage and the joint stage.

Given pictures ``x`` and their encoding ``(mean, logvar)``, :func:`losses` draws the
reparameterised latent and a prior sample, decodes both, takes the discriminator's step
(the mean of three cross-entropies: real, reconstruction, prior sample; skipped while the
discriminator's loss is under ``d_floor``, Larsen et al.'s equilibrium rule, so that a
discriminator that already wins by far leaves the generator a gradient) and returns the
encoder's loss (KL + ``feat`` × the feature MSE on the discriminator's third conv +
``pixel`` × the pixel MSE) and the generator's (the same reconstruction terms + ``gan`` ×
minus the discriminator's loss on the fakes). The caller backpropagates them — the VAE-GAN
stage into the encoder and generator alone, the joint stage with the controller's loss
added to the encoder's.
"""

from __future__ import annotations

import torch

from .nets import kl_loss


def _normal(like: torch.Tensor, gen) -> torch.Tensor:
    # Drawn on the CPU (a seeded torch.Generator is a CPU one), then moved: the same draws on
    # --device cpu and cuda.
    return torch.randn(like.shape, generator=gen, dtype=like.dtype).to(like.device)


def losses(net, disc, bce, pr: dict, x, mean, logvar, opt_d, image_size: int, gen=None):
    """The discriminator's step on ``x`` and the encoder's and generator's losses.

    ``gen``: the generator of the draws (``None``: torch's global one, which the trainer's
    checkpoints carry). Returns ``(loss_e, loss_g, stats)``, ``stats`` the figures the
    trainer logs (``loss_d``, ``feature_mse``, ``pixel_mse``, ``gan``)."""
    z = mean + _normal(mean, gen) * torch.exp(0.5 * logvar)
    recon = net.generator(z)
    prior = net.generator(_normal(z, gen))
    dr, _ = disc(x)
    dx, _ = disc(recon.detach())
    dp, _ = disc(prior.detach())
    ones, zeros = torch.ones_like(dr), torch.zeros_like(dr)
    loss_d = (bce(dr, ones) + bce(dx, zeros) + bce(dp, zeros)) / 3
    if loss_d.item() > pr["d_floor"]:
        opt_d.zero_grad()
        loss_d.backward()
        opt_d.step()
    # the encoder and generator, against the discriminator as it is after its step
    _, fr = disc(x)
    dx, fx = disc(recon)
    dp, _ = disc(prior)
    feat = torch.mean((fr.detach() - fx) ** 2)
    pix = torch.mean((x - recon) ** 2)
    gan = (bce(dx, ones) + bce(dp, ones)) / 2  # = minus the discriminator's loss on fakes
    recon_terms = pr["feat"] * feat + pr["pixel"] * pix
    loss_e = kl_loss(mean, logvar, image_size) + recon_terms
    loss_g = recon_terms + pr["gan"] * gan
    stats = {"loss_d": loss_d.item(), "feature_mse": feat.item(), "pixel_mse": pix.item(), "gan": gan.item()}
    return loss_e, loss_g, stats
