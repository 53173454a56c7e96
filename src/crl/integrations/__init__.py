"""Bridges to other RL libraries (extra ``crl[rl]``): ``crl.integrations.sb3`` for Stable-Baselines3."""

SB3_PREFIX = "sb3:"
"""A policy source ``sb3:PATH`` names a Stable-Baselines3 model zip (``crl evaluate``, ``crl collect``)."""
