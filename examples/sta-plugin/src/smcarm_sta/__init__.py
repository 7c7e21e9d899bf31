"""smcarm-sta: a super-twisting sliding-mode law, installed as an smcarm plugin."""

from .law import LAW

__all__ = ["LAW"]
