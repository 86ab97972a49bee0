"""Inspection outputs (TensorBoard)."""
