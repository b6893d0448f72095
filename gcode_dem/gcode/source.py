"""Where the text comes from: a path or a stream, checked to be text G-code."""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO, TextIO

import numpy as np

from ..errors import GcodeDemError


class GcodeError(GcodeDemError):
    """A G-code file that cannot be read; names the file, line and offending text."""

    def __init__(self, source: str, message: str, line: int | None = None, text: str = ""):
        where = f"{source}:{line}" if line is not None else source
        snippet = f": {text.strip()[:80]!r}" if text else ""
        super().__init__(f"{where}: {message}{snippet}")
        self.source = source
        self.line = line


def load(source: str | Path | BinaryIO | TextIO) -> tuple[bytes, str]:
    if isinstance(source, str | Path):
        name = str(source)
        path = Path(source)
        try:
            return path.read_bytes(), name
        except FileNotFoundError:
            raise GcodeError(name, "no such file") from None
        except IsADirectoryError:
            raise GcodeError(name, "is a directory, not a G-code file") from None
        except PermissionError:
            raise GcodeError(name, "permission denied") from None
        except OSError as exc:
            raise GcodeError(name, f"cannot read ({exc.strerror})") from None
    name = str(getattr(source, "name", "<stream>"))
    data = source.read()
    if isinstance(data, str):
        data = data.encode("utf-8", errors="replace")
    if not isinstance(data, bytes | bytearray):
        raise GcodeError(name, "stream gave neither text nor bytes")
    return bytes(data), name


def check_text(buf: bytes, name: str) -> None:
    if not buf.strip():
        raise GcodeError(name, "empty file")
    head = buf[:65536]
    if head.startswith(b"GCDE"):
        raise GcodeError(name, "binary G-code (.bgcode) is not supported; export plain text G-code")
    if b"\x00" in head:
        raise GcodeError(name, "binary file, not G-code (NUL bytes)")
    controls = sum(head.count(bytes([c])) for c in range(1, 32) if c not in (9, 10, 13))
    if controls > 0.01 * len(head):
        raise GcodeError(name, "binary file, not G-code (control bytes)")


def line_text(buf: bytes, starts: np.ndarray, ends: np.ndarray, ln: int) -> str:
    """Line ``ln`` (0-based) of ``buf``, decoded."""
    return buf[starts[ln] : ends[ln]].decode("utf-8", "replace")
