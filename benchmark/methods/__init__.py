"""Methods behind one interface; see :mod:`benchmark.methods.registry`.

``get_method("ddpg-her").train(lambda: tasks.make("Reach"), None, 20_000, seed=0)``
"""

from benchmark.methods.registry import (
    ENTRY_POINT_GROUP,
    Method,
    get_method,
    method_names,
    register_method,
)

__all__ = ["ENTRY_POINT_GROUP", "Method", "get_method", "method_names", "register_method"]
