"""Evaluation of FeelWorld checkpoints: metrics, decoders, tables and figures (`feelworld-eval`)."""
