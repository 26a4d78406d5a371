"""The files our FTP server serves: a read-only tree of generated files, and its path rules.

Nothing here touches the disk. Every file is a function that makes its bytes when it is opened
(so ``@PARAM/param.pck`` holds the values in force at that moment); directories are the path
prefixes of the files. A path is ASCII, ``/``-separated, with an optional ``?key=value&...``
query naming a variant of a file (``@PARAM/param.pck?withdefaults=1``). ``..``, backslashes,
control characters and embedded NULs are refused before any lookup.
"""

from __future__ import annotations

import errno
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from continuum_payload.errors import PayloadInitError, PayloadOperationError
from mavlink_bridge.component_metadata import GENERAL_PATH, PARAMETER_PATH, MetadataFiles
from mavlink_bridge.ftp_codec import FtpError
from mavlink_bridge.param_pack import param_pck
from mavlink_bridge.params import ParamStore

PARAM_PCK_PATH = "@PARAM/param.pck"
MAX_NAME = 200  # a listing entry ("F" name TAB size NUL) always fits one 239-byte reply


class FtpSetupError(PayloadInitError, ValueError):
    """An FTP server or served tree built as it cannot serve: a bad served path, a path both
    file and directory, no session allowed."""


class FtpFileError(PayloadOperationError):
    """A request the tree cannot serve, as the NAK that answers it."""

    def __init__(self, code: FtpError, message: str, err: int | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.errno = err


@dataclass(frozen=True, slots=True)
class VirtualFile:
    """``content(query)`` makes the bytes; ``queries`` = {key: test of a value}: a query
    with another key, or a value its test refuses, names no file."""

    content: Callable[[Mapping[str, str]], bytes]
    queries: Mapping[str, Callable[[str], bool]] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class DirEntry:
    name: str
    is_dir: bool
    size: int = 0


@dataclass(frozen=True, slots=True)
class ParsedPath:
    parts: tuple[str, ...]
    query: dict[str, str]

    @property
    def text(self) -> str:
        return "/".join(self.parts)


def parse_path(raw: bytes) -> ParsedPath:
    """The path a request names, or FtpFileError (FAIL_ERRNO EACCES/EINVAL) if it is refused.

    Trailing NULs are dropped (clients may send the C terminator); leading ``/`` and ``.``
    components mean the root."""
    raw = raw.rstrip(b"\x00")
    if b"\x00" in raw:
        raise FtpFileError(FtpError.FAIL_ERRNO, "path holds a NUL byte", errno.EINVAL)
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise FtpFileError(FtpError.FAIL_ERRNO, "path is not ASCII", errno.EINVAL) from None
    if any(ord(c) < 0x20 or ord(c) == 0x7F for c in text) or "\\" in text:
        raise FtpFileError(FtpError.FAIL_ERRNO, f"path {text!r} holds a control character "
                           "or backslash", errno.EINVAL)
    path, _, query_text = text.partition("?")
    parts = tuple(p for p in path.split("/") if p not in ("", "."))
    if ".." in parts:
        raise FtpFileError(FtpError.FAIL_ERRNO, f"path {text!r} leaves the served tree",
                           errno.EACCES)
    query: dict[str, str] = {}
    for item in filter(None, query_text.split("&")):
        key, _, value = item.partition("=")
        query[key] = value
    return ParsedPath(parts, query)


class VirtualTree:
    """Files by path (``"@PARAM/param.pck"``); the directories are their prefixes."""

    def __init__(self, files: Mapping[str, VirtualFile]) -> None:
        self._files: dict[tuple[str, ...], VirtualFile] = {}
        self._dirs: set[tuple[str, ...]] = {()}
        for path, vfile in files.items():
            try:
                parsed = parse_path(path.encode("ascii"))
            except FtpFileError as exc:
                raise FtpSetupError(f"bad served path {path!r}: {exc}") from None
            if (not parsed.parts or parsed.query
                    or any(len(part) > MAX_NAME for part in parsed.parts)):
                raise FtpSetupError(f"bad served path {path!r}")
            self._files[parsed.parts] = vfile
            for i in range(len(parsed.parts)):
                self._dirs.add(parsed.parts[:i])
        if set(self._files) & self._dirs:
            raise FtpSetupError("a served path is both a file and a directory")

    def read(self, raw: bytes) -> tuple[str, bytes]:
        """(path as text, content) of the file ``raw`` names, or FtpFileError."""
        parsed = parse_path(raw)
        if parsed.parts in self._dirs:
            raise FtpFileError(FtpError.FAIL_ERRNO, f"{parsed.text or '/'} is a directory",
                               errno.EISDIR)
        vfile = self._files.get(parsed.parts)
        if vfile is None:
            raise FtpFileError(FtpError.FILE_NOT_FOUND, f"no file {parsed.text!r}")
        for key, value in parsed.query.items():
            accepts = vfile.queries.get(key)
            if accepts is None or not accepts(value):
                raise FtpFileError(FtpError.FILE_NOT_FOUND,
                                   f"{parsed.text} has no variant {key}={value}")
        return parsed.text, vfile.content(parsed.query)

    def list(self, raw: bytes) -> list[DirEntry]:
        """Entries of the directory ``raw`` names (directories first, then files, by name)."""
        parsed = parse_path(raw)
        if parsed.parts in self._files:
            raise FtpFileError(FtpError.FAIL_ERRNO, f"{parsed.text} is not a directory",
                               errno.ENOTDIR)
        if parsed.parts not in self._dirs:
            raise FtpFileError(FtpError.FILE_NOT_FOUND, f"no directory {parsed.text!r}")
        depth = len(parsed.parts)
        dirs = sorted(d[depth] for d in self._dirs
                      if len(d) == depth + 1 and d[:depth] == parsed.parts)
        files = sorted((p[depth], f) for p, f in self._files.items()
                       if len(p) == depth + 1 and p[:depth] == parsed.parts)
        return ([DirEntry(name, True) for name in dirs]
                + [DirEntry(name, False, len(f.content({}))) for name, f in files])


def _index(value: str) -> bool:
    return value.isascii() and value.isdigit() and len(value) <= 5


def payload_tree(store: ParamStore, metadata: MetadataFiles) -> VirtualTree:
    """What component 191 serves: the packed parameters (values now; ``?withdefaults=1`` adds
    the table defaults, ``?start=N&count=M`` a slice, as ArduPilot's) and the two metadata
    files."""
    def pck(q: Mapping[str, str]) -> bytes:
        return param_pck(store, with_defaults=q.get("withdefaults") == "1",
                         start=int(q.get("start", "0")),
                         count=int(q["count"]) if "count" in q else None)

    return VirtualTree({
        PARAM_PCK_PATH: VirtualFile(pck, {"withdefaults": lambda v: v in ("0", "1"),
                                          "start": _index, "count": _index}),
        GENERAL_PATH: VirtualFile(lambda _q: metadata.general),
        PARAMETER_PATH: VirtualFile(lambda _q: metadata.parameter),
    })
