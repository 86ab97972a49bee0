"""DDPG training (collector, buffer, loss, checkpoints) and the policy cache."""
