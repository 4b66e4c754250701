"""The field paths of a decoded message (``csdw inspect``, and errors about a field the map names).

Works on the three decoded forms the reader produces: dicts (JSON), the
``SimpleNamespace`` classes of ``mcap_ros2`` (their ``__slots__``), and protobuf
messages (their descriptor's fields).
"""

from __future__ import annotations

from typing import Any

_MAX_DEPTH = 8


def children(obj: Any) -> list[tuple[str, Any]] | None:
    """``[(name, value), ...]`` of a structured value, or None for a leaf."""
    if isinstance(obj, dict):
        return [(str(k), v) for k, v in obj.items()]
    desc = getattr(obj, "DESCRIPTOR", None)
    if desc is not None and hasattr(desc, "fields"):
        return [(f.name, getattr(obj, f.name)) for f in desc.fields]
    slots = getattr(type(obj), "__slots__", None)
    if slots and not isinstance(obj, (str, bytes)):
        return [(n, getattr(obj, n)) for n in slots if not n.startswith("_")]
    if hasattr(obj, "__dict__") and not callable(obj):
        return [(k, v) for k, v in vars(obj).items() if not k.startswith("_")]
    return None


def _is_seq(v: Any) -> bool:
    if isinstance(v, (str, bytes, bytearray, dict)):
        return False
    return isinstance(v, (list, tuple)) or (hasattr(v, "__len__") and hasattr(v, "__getitem__"))


def field_paths(msg: Any, prefix: str = "", depth: int = 0) -> list[tuple[str, str]]:
    """Numeric, name and stamp fields of a decoded message.

    Returns:
        ``[(path, kind), ...]`` in message order, ``kind`` being ``"[N]"`` for a
        sequence of N numbers, strings or structures (a ``[N]`` pose list is one
        entry), ``""`` for a number, ``"stamp"`` for a time (``sec``/``nanosec`` and
        the like), ``"bytes[N]"`` for a byte payload.
    """
    out: list[tuple[str, str]] = []
    kids = children(msg)
    if kids is None or depth > _MAX_DEPTH:
        return out
    for name, v in kids:
        path = f"{prefix}{name}"
        if isinstance(v, bool) or isinstance(v, (int, float)):
            out.append((path, ""))
        elif isinstance(v, (bytes, bytearray)):
            out.append((path, f"bytes[{len(v)}]"))
        elif isinstance(v, str):
            continue
        elif _is_seq(v):
            items = list(v)
            if items and not isinstance(items[0], (int, float, str)) and children(items[0]):
                inner = field_paths(items[0], f"{path}[0].", depth + 1)
                out.append((path, f"[{len(items)}]"))
                out.extend(inner)
            else:
                out.append((path, f"[{len(items)}]"))
        elif is_stamp(v):
            out.append((path, "stamp"))
        else:
            out.extend(field_paths(v, f"{path}.", depth + 1))
    return out


def describe_fields(msg: Any) -> str:
    """``"header.stamp name[6] position[6]"``: the paths of :func:`field_paths`, space-separated."""
    return " ".join(f"{p}{k if k != 'stamp' else ''}" for p, k in field_paths(msg))


STAMP_PAIRS = (("sec", "nanosec"), ("sec", "nsec"), ("seconds", "nanos"))
"""Field pairs of a structured time: ROS 2 ``builtin_interfaces/Time``, Foxglove, protobuf."""


def _field_in(obj: Any, name: str) -> bool:
    return (name in obj) if isinstance(obj, dict) else hasattr(obj, name)


def is_stamp(obj: Any) -> bool:
    """Whether ``obj`` is a structured stamp :func:`_stamp_ns` reads."""
    if isinstance(obj, (int, float, str, bytes, list, tuple)):
        return False
    return any(_field_in(obj, a) and _field_in(obj, b) for a, b in STAMP_PAIRS)
