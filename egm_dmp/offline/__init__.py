"""Offline work: the closed-loop simulator, the paper's setups, synthetic and recorded
demonstrations, figures.
"""
