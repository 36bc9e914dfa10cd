"""navsim-lite: open-loop, non-reactive NAVSIM-style scoring of driving planners.

The evaluation core (this package, ``metrics`` and ``data_adapters``) never imports torch.
"""

__version__ = "0.1.0"
