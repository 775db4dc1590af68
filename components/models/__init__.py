"""Observation encoder, 1-D temporal U-Net, DDPM/DDIM and the training loop (paper sections III-C, III-D)."""
