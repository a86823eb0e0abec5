"""Evaluation: reconstruction and generation metrics, the listening report and plots."""
