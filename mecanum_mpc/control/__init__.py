"""Controllers: the protocol, the feed-forward, the NMPC and the cascaded PI+Sat baseline."""

from .base import Controller, ControlOutput, Feedforward, StepInfo

__all__ = ["Controller", "ControlOutput", "StepInfo", "Feedforward"]
