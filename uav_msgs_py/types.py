"""Message classes by their ROS type names, as the graph gives them ('pkg/msg/Type')."""
from __future__ import annotations

import importlib


def message_class(type_name: str):
    """The Python class of ``pkg/msg/Type`` (or ``pkg/Type``), imported now.

    ValueError for a name of another shape, LookupError for a type not installed here.
    """
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts) or parts[1] != "msg":
        raise ValueError(f"invalid message type {type_name!r}: expected 'package/msg/Type'")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError):
        raise LookupError(f"message type {type_name!r} is not installed in this Python environment") from None
