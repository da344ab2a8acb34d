"""Evaluation: closed-loop rollouts of any controller, SPEC §4's metrics and tracking plots."""
