"""The physics discriminator: model, training, metrics and candidate scoring (paper §3.4, appendix B.4)."""
