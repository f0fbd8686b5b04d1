"""JSON of a housekeeping packet's live message and archive record, each value formatted once.

Formatting the floats is most of the cost of encoding a TM message (``float.__repr__`` is about
0.7 µs a value on the 2-core ground machine), and every housekeeping packet used to be encoded
twice: for the live stream (``{"type":"tm",...,"params":{name:{"value","limit"}}}``, on the event
loop) and for the archive (``{"packet",...,"values":{name: value}}``, on the ingest thread).
:meth:`groundops.telemetry.TelemetryStore.update_packet_json` formats each value once while it
stores it and builds both texts from these pieces, byte for byte what ``json.JSONEncoder`` with
the stream's and the archive's settings makes of the same dicts (a test compares them); anything
it is not sure to reproduce (a non-ASCII string, a type other than float, int, bool or str) makes
it give up and the caller uses the encoders.

Why the pieces are exact: the C encoder writes a finite float with ``float.__repr__``, an int
with ``int.__repr__``, booleans as ``true``/``false``; for an ASCII string the stream's escaping
(``ensure_ascii=False``) and the archive's (``ensure_ascii=True``) are the same function's output.
"""

from __future__ import annotations

from json.encoder import encode_basestring_ascii as encode_ascii
from typing import Any

float_repr = float.__repr__
int_repr = int.__repr__
#: A limit state (None: no limits) as JSON.
LIMIT_JSON: dict[Any, str] = {None: "null", "ok": '"ok"', "warning": '"warning"',
                              "critical": '"critical"'}
#: Parameter name -> (``"name":{"value":``, ``"name":``): its keys in the two texts.
KEYS: dict[str, tuple[str, str]] = {}

__all__ = ["KEYS", "LIMIT_JSON", "TmMessage", "assemble", "encode_ascii", "float_repr",
           "int_repr", "keys_of"]


class TmMessage(dict):  # type: ignore[type-arg]
    """A live ``tm`` message (a plain dict to every listener) that carries its stream JSON.

    Attributes:
        stream_text: What ``json.dumps(self, separators=(",", ":"), ensure_ascii=False)`` gives,
            made on the ingest thread so the WebSocket hub does not encode the message again.
    """

    __slots__ = ("stream_text",)


def keys_of(name: str) -> tuple[str, str] | None:
    """The JSON keys of parameter ``name`` (cached in :data:`KEYS`); None if not ASCII."""
    if not (type(name) is str and name.isascii()):
        return None
    k = encode_ascii(name)
    keys = KEYS[name] = (k + ':{"value":', k + ":")
    return keys


def assemble(packet: str, seq: int, obt_ns: int, ground_ns: int, stream: list[str],
             archive: list[str]) -> tuple[str, bytes] | None:
    """Both texts from the per-parameter pieces (``"name":{"value":v,"limit":s}`` and
    ``"name":v``), or None if a header field is not one this module formats exactly."""
    if (type(seq) is not int or type(obt_ns) is not int or type(ground_ns) is not int
            or type(packet) is not str or not packet.isascii()):
        return None
    head = (f"\"packet\":{encode_ascii(packet)},\"seq\":{seq},\"obt_ns\":{obt_ns},"
            f"\"ground_ns\":{ground_ns},")
    return ('{"type":"tm",' + head + '"params":{' + ",".join(stream) + "}}",
            ("{" + head + '"values":{' + ",".join(archive) + "}}").encode())
