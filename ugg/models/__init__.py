"""Learned models shared by the generator and the discriminator: point-cloud tokens and safetensors checkpoints."""
