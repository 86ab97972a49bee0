"""Batched grid rollouts, one path for every controller."""
