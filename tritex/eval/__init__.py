"""Evaluation: ground-truth deformations, scores of a transfer against them, and the metrics."""
