"""Training: the training loop, single process or under torchrun (`train`)."""
