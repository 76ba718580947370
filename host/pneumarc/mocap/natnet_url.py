"""The URL that names a NatNet stream, as ``host sim`` prints it and as a user types it:
``natnet://HOST[:DATA_PORT]...`` for unicast, ``natnet://GROUP[:DATA_PORT]?server=SERVER...`` for
multicast; the grammar is :func:`parse_natnet_url`'s.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from pneumarc.errors import PneumaError

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
BITSTREAMS: tuple[tuple[int, int], ...] = ((3, 0), (3, 1), (4, 0), (4, 1))
_ALIASES = {"3": (3, 1), "4": (4, 1)}
_FORMS = (
    "natnet://HOST[:DATA_PORT][?command_port=N&bitstream=M.m] (unicast) or "
    "natnet://GROUP[:DATA_PORT]?server=HOST[&command_port=N&interface=IP&bitstream=M.m] (multicast)"
)
_KEYS = ("command_port", "bitstream", "server", "interface")


@dataclass(frozen=True)
class NatNetURL:
    """A parsed mocap URL (see :func:`parse_natnet_url`)."""

    host: str
    """The server (unicast) or the multicast group."""
    data_port: int
    command_port: int
    server: str
    """Where commands go: ``host`` for unicast, the ``server`` query for multicast."""
    interface: str
    """The local interface that joins the multicast group (unused for unicast)."""
    bitstream: tuple[int, int] | None
    multicast: bool

    @property
    def url(self) -> str:
        """The URL written back in full."""
        query = [f"command_port={self.command_port}"]
        if self.multicast:
            query = [f"server={self.server}", *query, f"interface={self.interface}"]
        if self.bitstream is not None:
            query.append(f"bitstream={self.bitstream[0]}.{self.bitstream[1]}")
        return f"natnet://{self.host}:{self.data_port}?" + "&".join(query)


def _bad(url: str, why: str) -> PneumaError:
    return PneumaError(f"bad mocap URL {url!r}: {why}; expected {_FORMS}")


def parse_bitstream(text: str) -> tuple[int, int]:
    """``"4.1"`` -> (4, 1); ``"3"`` and ``"4"`` are 3.1 and 4.1. Raises PneumaError."""
    text = text.strip()
    if text in _ALIASES:
        return _ALIASES[text]
    try:
        major, minor = (int(p) for p in text.split("."))
    except ValueError:
        major = minor = -1
    if (major, minor) not in BITSTREAMS:
        valid = ", ".join(f"{a}.{b}" for a, b in BITSTREAMS)
        raise PneumaError(f"unsupported NatNet bitstream {text!r}: expected one of {valid} (or 3, 4)")
    return major, minor


def _ip(text: str) -> ipaddress.IPv4Address | None:
    try:
        addr = ipaddress.ip_address(text)
    except ValueError:
        return None
    return addr if isinstance(addr, ipaddress.IPv4Address) else None


def parse_natnet_url(url: str) -> NatNetURL:
    """Reads a mocap URL; a bad one raises a one-line PneumaError naming both valid forms.

    Two forms::

        natnet://HOST[:DATA_PORT][?command_port=N][&bitstream=M.m]
        natnet://GROUP[:DATA_PORT]?server=SERVER[&command_port=N][&interface=LOCAL_IP][&bitstream=M.m]

    **Unicast** (HOST is not a multicast address): the server (Motive, or the virtual rig) is at
    HOST and takes commands on ``HOST:command_port``. Frames come back to the client's command
    socket, as Motive sends them in unicast mode (and the virtual rig with ``--natnet-unicast``),
    and, when HOST is an address of this machine, also to ``HOST:DATA_PORT``, where the virtual
    rig sends them by default (``natnet://127.0.0.1:1511?command_port=1510&bitstream=4.1``).

    **Multicast** (GROUP in 224.0.0.0/4, Motive's default 239.255.42.99): frames arrive on
    ``GROUP:DATA_PORT``, joined on the interface ``LOCAL_IP``; commands go to
    ``SERVER:command_port``. ``interface`` defaults to 127.0.0.1 when SERVER is a loopback address
    and to any interface (0.0.0.0, the route to the group decides) otherwise.

    Defaults: DATA_PORT 1511, command_port 1510 (Motive's). ``bitstream`` (``3.0``, ``3.1``,
    ``4.0``, ``4.1``; ``3`` and ``4`` mean 3.1 and 4.1) is the bitstream to decode: when the
    server streams another one, the client asks it to change (Motive 3.x and the virtual rig do);
    without ``bitstream``, the client decodes what the server says it streams.
    """
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as e:
        raise _bad(url, str(e)) from e
    if parts.scheme != "natnet" or not parts.hostname:
        raise _bad(url, "not a natnet:// URL with a host")
    if parts.path not in ("", "/"):
        raise _bad(url, f"unexpected path {parts.path!r}")
    query = parse_qs(parts.query, keep_blank_values=True)
    unknown = sorted(set(query) - set(_KEYS))
    if unknown:
        raise _bad(url, f"unknown parameter {unknown[0]!r}")
    repeated = [k for k, v in query.items() if len(v) > 1]
    if repeated:
        raise _bad(url, f"{repeated[0]} given twice")
    q = {k: v[0] for k, v in query.items()}
    try:
        command_port = int(q.get("command_port", DEFAULT_COMMAND_PORT))
    except ValueError:
        raise _bad(url, f"command_port {q['command_port']!r} is not a number") from None
    if not 0 < command_port < 65536:
        raise _bad(url, f"command_port {command_port} is not a UDP port")
    if port == 0:
        raise _bad(url, "data port 0 is not a UDP port")
    try:
        bitstream = parse_bitstream(q["bitstream"]) if "bitstream" in q else None
    except PneumaError as e:
        raise _bad(url, str(e)) from None
    host = parts.hostname
    addr = _ip(host)
    multicast = addr is not None and addr.is_multicast
    if multicast:
        server = q.get("server", "")
        if not server:
            raise _bad(url, f"{host} is a multicast group, so the server's address must be given as server=HOST")
        server_ip = _ip(server)
        default_if = "127.0.0.1" if server_ip is not None and server_ip.is_loopback else "0.0.0.0"
        interface = q.get("interface", default_if)
        if _ip(interface) is None:
            raise _bad(url, f"interface {interface!r} is not an IPv4 address of this machine")
    else:
        for key in ("server", "interface"):
            if key in q:
                raise _bad(url, f"{key}= is for a multicast GROUP; {host} is a unicast server")
        server, interface = host, ""
    return NatNetURL(host, port or DEFAULT_DATA_PORT, command_port, server, interface, bitstream, multicast)
