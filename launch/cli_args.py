"""argparse types that validate ports, endpoints and paths where they are parsed.

Each type raises :class:`argparse.ArgumentTypeError`, so a bad value ends the command
line at once (exit code 2) with the option and the value named, before any heavy module
is imported. Standard library only: ``nao-duet --help`` must stay fast.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from urllib.parse import urlsplit

DEFAULT_ESTOP_PORT = "/dev/ttyACM0"
"""The e-stop's serial port everywhere: Arduino-class boards with native USB (Leonardo,
Micro, Uno R4, RP2040, SAMD) enumerate as USB CDC-ACM devices, ``/dev/ttyACM*`` on Linux."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, and keeps the description's line breaks."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return "\n".join(indent + line for line in text.splitlines())

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


def port_number(text: str, allow_zero: bool = False) -> int:
    """A TCP port 1-65535 (0, any free port, with ``allow_zero``)."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    low = 0 if allow_zero else 1
    if not low <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not a TCP port {low}-65535")
    return port


def any_port(text: str) -> int:
    """A TCP port 0-65535, 0 meaning any free one."""
    return port_number(text, allow_zero=True)


def tcp_url_problem(url: str, allow_wildcard: bool = False) -> str:
    """Why ``url`` is not ``tcp://HOST:PORT`` (``tcp://HOST:*`` with ``allow_wildcard``), or ``""``.

    The one check of a TCP address: a robot URL (``robot.url``, ``stream --robot``) and a
    ZeroMQ endpoint (``human.endpoint``, ``publish --endpoint``).
    """
    if not url.startswith("tcp://"):
        return "the scheme must be tcp://"
    if allow_wildcard and url.endswith(":*"):
        return "" if url[len("tcp://") : -2] else "no host"
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        return "the port must be a number 1-65535"
    if not parts.hostname:
        return "no host"
    if port is None:
        return "no port (e.g. tcp://127.0.0.1:9559)"
    if port == 0:
        return "the port must be a number 1-65535"
    if parts.path.strip("/") or parts.query or parts.fragment:
        return "nothing may follow HOST:PORT"
    return ""


def robot_url(text: str) -> str:
    """``tcp://HOST:PORT`` of a shim or a simulated NAO."""
    problem = tcp_url_problem(text)
    if problem:
        raise argparse.ArgumentTypeError(f"{text!r} is not tcp://HOST:PORT: {problem}")
    return text


def zmq_endpoint(text: str) -> str:
    """A ZeroMQ endpoint: ``tcp://HOST:PORT`` (``tcp://HOST:*``: any free port) or ``ipc://PATH``."""
    if text.startswith("ipc://") and len(text) > len("ipc://"):
        return text
    problem = tcp_url_problem(text, allow_wildcard=True)
    if problem:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not tcp://HOST:PORT, tcp://HOST:* or ipc://PATH: {problem}"
        )
    return text


def _existing(text: str, folder: bool) -> Path:
    """``text`` as a path that names an existing folder (``folder``) or file."""
    path = Path(text)
    want, other = ("folder", "file") if folder else ("file", "folder")
    if path.is_dir() if folder else path.is_file():
        return path
    if not path.exists():
        problem = f"no such {want}"
    elif path.is_file() or path.is_dir():
        problem = f"is a {other}, not a {want}"
    else:  # a device, a pipe, a socket
        problem = f"is not a {want}"
    raise argparse.ArgumentTypeError(f"{text!r}: {problem}")


def existing_file(text: str) -> Path:
    """A path that names an existing file."""
    return _existing(text, folder=False)


def existing_dir(text: str) -> Path:
    """A path that names an existing folder."""
    return _existing(text, folder=True)


def new_file(text: str) -> Path:
    """A file to write: not a folder, and its folder exists (or can be made later)."""
    path = Path(text)
    if not text or path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} names a folder, not a file")
    if path.parent.exists() and not path.parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r}: {path.parent} is not a folder")
    return path


def positive_seconds(text: str) -> float:
    """A finite time > 0 [s]."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a time > 0 s")
    return value


MODEL_SUFFIXES = (".json", ".safetensors")


def model_file(text: str) -> str:
    """A saved interaction model: ``MODEL``, ``MODEL.json`` or ``MODEL.safetensors``
    (``nao-duet train --out MODEL`` writes the two files); its ``.json`` must exist."""
    path = Path(text)
    stem = path.with_suffix("") if path.suffix in MODEL_SUFFIXES else path
    json_path = stem.with_name(stem.name + ".json")
    if json_path.is_file():
        return text
    if path.suffix and path.suffix not in MODEL_SUFFIXES:
        raise argparse.ArgumentTypeError(
            f"{text!r} is a {path.suffix} file, not a model: give MODEL, MODEL.json or"
            " MODEL.safetensors (as `nao-duet train --out MODEL` writes)"
        )
    raise argparse.ArgumentTypeError(f"{text!r}: no model file {json_path}")
