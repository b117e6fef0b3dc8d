"""Deck-landing companion daemon (MPC-NE after Gupta et al., RA-L 2022)."""

__version__ = "0.1.0"
