"""The UGG generator (paper §3-§5): hand VAE, object VAE, U-ViT unified diffusion,
test-time adaptation, training stages and the ``ugg-v4`` generator.

Model (``denoiser``), noise scheduler (diffusers, ``diffusion.make_scheduler``)
and sampling procedure (``diffusion.sample``) are kept apart, as diffusers does.
"""
