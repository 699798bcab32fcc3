"""What ``scripts/ros2`` prints, computed without a ROS graph.

``scripts/ros2`` mimics the stock ros2cli (not installable from the PyPI wheels, and
rosidl_runtime_py with it) so that a running fleet can be inspected the usual way.  The parts
that decide what the user sees live here, free of rclpy, so they can be tested directly:

* messages as YAML the way ``ros2 topic echo`` prints them: fields in .msg order, nested
  mappings indented by two, sequences as block lists (numpy and ``array.array`` fields
  included), values longer than ``--truncate-length`` cut with ``'...'``, one ``---`` after
  each message;
* receive-rate statistics the way ``ros2 topic hz`` reports them: the mean interval's
  inverse, min / max, the population standard deviation of the intervals, and the window;
* parameter values the way ``ros2 param get`` phrases them (``Integer value is: 4``);
* the QoS a reader needs to hear every publisher of a topic (``choose_qos``).

The walker needs nothing but ``get_fields_and_field_types()``, which every rosidl-generated
Python message has (it lists the fields in .msg order; ``__slots__`` also holds
``_check_fields``), so it works on any object that offers it.
"""
from __future__ import annotations

import array
import math
import re
import sys
from collections import deque
from dataclasses import dataclass

import numpy as np
import yaml

DEFAULT_TRUNCATE_LENGTH = 128      # ros2 topic echo's default
DEFAULT_WINDOW = 10000             # ros2 topic hz's default, in intervals
SEPARATOR = "---"

_SEQUENCES = (list, tuple, array.array, np.ndarray)


def is_message(obj) -> bool:
    return hasattr(obj, "get_fields_and_field_types") and not isinstance(obj, type)


def _element_type_name(t: str) -> str:
    """A field type as ros2cli names an element type: ``double``, ``string``,
    ``geometry_msgs/msg/PoseStamped`` (the Python API says ``geometry_msgs/PoseStamped``)."""
    t = t.strip()
    if t.startswith(("string", "wstring")):
        return "wstring" if t.startswith("w") else "string"      # bounded strings too
    if "/" in t and t.count("/") == 1:
        pkg, name = t.split("/")
        return f"{pkg}/msg/{name}"
    return t


def abbreviate_array(value, field_type: str) -> str:
    """``--no-arr``'s placeholder for an array field, from its declared type."""
    m = re.fullmatch(r"sequence<(.+?)(?:,\s*(\d+))?>", field_type)
    if m:
        elem = _element_type_name(m.group(1))
        if m.group(2) is not None:
            return f"<sequence type: {elem}[{m.group(2)}], length: {len(value)}>"
        return f"<sequence type: {elem}, length: {len(value)}>"
    m = re.fullmatch(r"(.+)\[(\d+)\]", field_type)
    if m:
        return f"<array type: {_element_type_name(m.group(1))}[{m.group(2)}]>"
    return "unknown"


def to_plain(value, *, field_type: str | None = None, truncate_length: int | None = None,
             no_arr: bool = False, no_str: bool = False):
    """``value`` (a message, a field value) as plain dicts, lists and scalars, in field order.

    Strings and sequences longer than ``truncate_length`` keep that many characters or
    elements followed by ``'...'`` (ros2cli's convention); ``no_arr`` / ``no_str`` replace
    array and string fields of a message by a short placeholder.  Numpy scalars become
    Python numbers, so fixed-size numpy arrays (an Odometry covariance) print as lists.
    """
    kw = dict(truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)
    if isinstance(value, (bytes, bytearray)):
        # byte fields come as bytes: shown as characters, as ros2cli does
        text = "".join(chr(c) for c in value)
        if truncate_length is not None and len(text) > truncate_length:
            text = text[:truncate_length] + "..."
        return text
    if isinstance(value, str):
        if no_str:
            return f"<string length: <{len(value)}>>"
        if truncate_length is not None and len(value) > truncate_length:
            return value[:truncate_length] + "..."
        return value
    if isinstance(value, _SEQUENCES):
        if no_arr and field_type is not None:
            return abbreviate_array(value, field_type)
        items = list(value)
        cut = truncate_length is not None and len(items) > truncate_length
        if cut:
            items = items[:truncate_length]
        out = [to_plain(v, **kw) for v in items]
        if cut:
            out.append("...")
        return tuple(out) if isinstance(value, tuple) else out
    if isinstance(value, dict):
        return {to_plain(k): to_plain(v, **kw) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (bool, int, float)) or value is None:
        return value
    if is_message(value):
        return {name: to_plain(getattr(value, name), field_type=ftype, **kw)
                for name, ftype in value.get_fields_and_field_types().items()}
    return str(value)


def message_to_yaml(msg, *, truncate_length: int | None = None, no_arr: bool = False,
                    no_str: bool = False, flow_style: bool = False) -> str:
    """``msg`` as YAML text (ends with a newline), block style unless ``flow_style``."""
    return value_to_text(msg, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str,
                         flow_style=flow_style)


def value_to_text(value, *, flow_style: bool = False, **kw) -> str:
    """A message or one field of it (``echo --field``) as YAML; a scalar field bare (YAML would
    add a document-end marker after it)."""
    plain = to_plain(value, **kw)
    if isinstance(plain, (dict, list, tuple)):
        return yaml.dump(plain, allow_unicode=True, width=sys.maxsize, default_flow_style=flow_style,
                         sort_keys=False)
    return f"{plain}\n"


def echo_text(msg, **kw) -> str:
    """One message (or field) as ``ros2 topic echo`` prints it: the YAML, then ``---``."""
    return value_to_text(msg, **kw) + SEPARATOR + "\n"


def get_field(msg, path: str):
    """The sub-field ``a.b.c`` of ``msg``; ValueError naming the first missing part."""
    value = msg
    for part in path.split("."):
        if not is_message(value) or part not in value.get_fields_and_field_types():
            raise ValueError(f"invalid field {path!r}: no field {part!r} in "
                             f"{type(value).__name__}")
        value = getattr(value, part)
    return value


# -- ros2 topic hz -----------------------------------------------------------------------------

@dataclass(frozen=True)
class RateStats:
    rate_hz: float
    min_s: float
    max_s: float
    std_s: float
    window: int          # intervals the figures are taken over


class RateWindow:
    """Arrival times of a topic's messages and the statistics ``ros2 topic hz`` prints.

    Keeps the last ``window`` intervals between consecutive arrivals.  A time earlier than
    the previous one (sim time restarted) clears the window, as ros2cli does.
    """

    def __init__(self, window: int = DEFAULT_WINDOW):
        if window <= 0:
            raise ValueError(f"window={window}: must be a positive integer")
        self.window = window
        self._intervals: deque[float] = deque(maxlen=window)
        self._last: float | None = None
        self.new = 0          # intervals added since the last report

    def add(self, t: float) -> None:
        if self._last is not None and t >= self._last:
            self._intervals.append(t - self._last)
            self.new += 1
        elif self._last is not None:
            self._intervals.clear()
            self.new = 0
        self._last = t

    def stats(self) -> RateStats | None:
        n = len(self._intervals)
        if n == 0:
            return None
        d = list(self._intervals)
        mean = sum(d) / n
        std = math.sqrt(sum((x - mean) ** 2 for x in d) / n)
        return RateStats(rate_hz=1.0 / mean if mean > 0 else 0.0, min_s=min(d), max_s=max(d),
                         std_s=std, window=n)

    def report(self) -> RateStats | None:
        """The statistics if an interval arrived since the last report, else None."""
        if self.new == 0:
            return None
        self.new = 0
        return self.stats()


def format_rate(s: RateStats) -> str:
    return (f"average rate: {s.rate_hz:.3f}\n"
            f"\tmin: {s.min_s:.3f}s max: {s.max_s:.3f}s std dev: {s.std_s:.5f}s window: {s.window}")


# -- ros2 param get --------------------------------------------------------------------------

# rcl_interfaces/msg/ParameterType codes -> (what ros2 param get says, the value's field)
_PARAM_KINDS = {
    1: ("Boolean value is:", "bool_value"),
    2: ("Integer value is:", "integer_value"),
    3: ("Double value is:", "double_value"),
    4: ("String value is:", "string_value"),
    5: ("Byte values are:", "byte_array_value"),
    6: ("Boolean values are:", "bool_array_value"),
    7: ("Integer values are:", "integer_array_value"),
    8: ("Double values are:", "double_array_value"),
    9: ("String values are:", "string_array_value"),
}
PARAM_NOT_SET = "Parameter not set."


def format_param_value(pv, hide_type: bool = False) -> str | None:
    """A ParameterValue (anything with ``type`` and the ``*_value`` fields) as ``ros2 param
    get`` prints it; None when the parameter is not set."""
    kind = _PARAM_KINDS.get(int(pv.type))
    if kind is None:
        return None
    label, attr = kind
    value = getattr(pv, attr)
    if isinstance(value, _SEQUENCES):
        value = [v.item() if isinstance(v, np.generic) else v for v in value]
    return str(value) if hide_type else f"{label} {value}"


# -- graph views ---------------------------------------------------------------------------

def is_hidden_name(name: str) -> bool:
    """A topic or node whose name has a token starting with ``_`` (ROS 2's hidden names)."""
    return any(tok.startswith("_") for tok in name.split("/") if tok)


def format_topic_list(names_and_types, show_types: bool = False) -> list[str]:
    """``ros2 topic list`` lines, sorted by name: ``/topic`` or ``/topic [pkg/msg/Type]``."""
    out = []
    for name, types in sorted(names_and_types):
        out.append(f"{name} [{', '.join(types)}]" if show_types else name)
    return out


def choose_qos(publishers: list[tuple[str, str]]) -> tuple[str, str]:
    """Reliability and durability of a reader that hears every publisher and their history.

    ``publishers`` holds each publisher's (reliability, durability) policy names.  As ros2cli
    does: RELIABLE only if every publisher is reliable (a reliable reader does not match a
    best-effort writer), TRANSIENT_LOCAL only if every publisher keeps history for late
    joiners (a transient-local reader does not match a volatile writer).  With no publisher
    yet, the reader that matches anything: BEST_EFFORT, VOLATILE.
    """
    if not publishers:
        return "BEST_EFFORT", "VOLATILE"
    rel = "RELIABLE" if all(r == "RELIABLE" for r, _ in publishers) else "BEST_EFFORT"
    dur = "TRANSIENT_LOCAL" if all(d == "TRANSIENT_LOCAL" for _, d in publishers) else "VOLATILE"
    return rel, dur
