"""Agents: Soft Actor-Critic (paper Section 4.2, Eqs. 7-10)."""
