"""The one reader of every file a user hands the toolkit: YAML and JSON, bounded.

Terrain and parameters files, run configs, search spaces, checkpoint manifests, export
sidecars and the suite's records all come through here, so each is read the same way:

* a **regular file** only (a FIFO, a device or a link to ``/dev/zero`` is refused before a
  byte is read; the file is opened non-blocking and checked with ``fstat``, so a FIFO swapped
  in after a check cannot hang the reader);
* at most ``limit`` bytes (:data:`TEXT_LIMIT` for text, :data:`HASH_LIMIT` for hashing);
* UTF-8 text (a byte-order mark is dropped);
* YAML without aliases (``*name``: a few hundred bytes of nested aliases expand to
  gigabytes), without duplicate keys, with text keys and plain JSON-like values only
  (a YAML date stays the text it was written as);
* JSON without duplicate keys;
* nested at most :data:`DEPTH_LIMIT` lists and mappings deep (a file of 200,000 brackets is
  refused, not a RecursionError).

Every problem raises the caller's error class (``error=``, default :class:`UserFileError`)
with one line naming the file; values quoted in messages go through :func:`clip`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import reprlib
import stat

import yaml

#: Largest YAML or JSON file read, bytes (the largest shipped manifest is about 8 kB).
TEXT_LIMIT = 4 << 20
#: Largest file hashed, bytes: far above any checkpoint or replay buffer a run writes (the
#: shipped model.zip files are under 2 MB, a million-transition buffer a few hundred MB),
#: far below a sparse or endless file.
HASH_LIMIT = 8 << 30
#: Deepest nesting of lists and mappings accepted (shipped files nest at most 5 deep).
DEPTH_LIMIT = 32
#: Longest quoted value in an error message, characters.
CLIP = 80
_CHUNK = 1 << 20


class UserFileError(ValueError):
    """A user file that cannot be read or parsed; the message is one line naming it."""


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother = 3, CLIP, CLIP
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 8


def clip(value, limit: int = CLIP) -> str:
    """``repr(value)`` on one line, cut to ``limit`` characters (``...`` marks the cut),
    without ever formatting a huge or deeply nested value in full."""
    return shorten(_REPR.repr(value), limit)


def shorten(text: str, limit: int = CLIP) -> str:
    """``text`` on one line (whitespace runs made one space), cut to ``limit`` characters."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def read_bytes(path, limit: int = TEXT_LIMIT, error: type[Exception] = UserFileError) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them."""
    with _open_regular(path, limit, error) as file:
        data = file.read(limit + 1)
    if len(data) > limit:  # grew after the size check
        raise error(f"{path}: larger than the {limit} bytes allowed")
    return data


def read_text(path, limit: int = TEXT_LIMIT, error: type[Exception] = UserFileError) -> str:
    """The UTF-8 text of the regular file ``path`` (byte-order mark dropped)."""
    data = read_bytes(path, limit, error)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        bad = clip(data[err.start : err.start + 4])
        raise error(f"{path}: not UTF-8 text (byte {err.start}: {bad})") from None


def sha256_file(path, limit: int = HASH_LIMIT, error: type[Exception] = UserFileError) -> str:
    """Hex SHA-256 of a regular file's bytes (what ``sha256sum`` prints), at most ``limit``."""
    digest = hashlib.sha256()
    read = 0
    with _open_regular(path, limit, error) as file:
        while chunk := file.read(_CHUNK):
            read += len(chunk)
            if read > limit:
                raise error(f"{path}: larger than the {limit} bytes allowed")
            digest.update(chunk)
    return digest.hexdigest()


def _open_regular(path, limit: int, error: type[Exception]):
    """``path`` opened for binary reading if it is a regular file of at most ``limit`` bytes.

    Opened with O_NONBLOCK so that a FIFO does not block the open; ``fstat`` of the open
    file (not ``stat`` of the name) decides, so nothing can be swapped in between."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise error(f"{path}: file not found") from None
    except OSError as err:
        raise error(f"{path}: cannot open it ({err.strerror})") from None
    info = os.fstat(fd)
    problem = None
    if not stat.S_ISREG(info.st_mode):
        problem = "not a regular file (a folder, device, FIFO or socket)"
    elif info.st_size > limit:
        problem = f"{info.st_size} bytes, larger than the {limit} allowed"
    if problem:
        os.close(fd)
        raise error(f"{path}: {problem}")
    os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader without aliases, duplicate keys, non-text keys or deep nesting,
    and with dates kept as text (so every value is one JSON can hold)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise yaml.YAMLError(
                f"aliases (*name) are not allowed, line {mark.line + 1}: repeat the value instead"
            )
        self._depth += 1
        if self._depth > DEPTH_LIMIT:
            mark = self.peek_event().start_mark
            raise yaml.YAMLError(f"nested deeper than {DEPTH_LIMIT} levels, line {mark.line + 1}")
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)  # merge keys (<<) arrive here, already alias-free
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, str):
                    raise yaml.YAMLError(
                        f"key {clip(key)} is not text, line {key_node.start_mark.line + 1}"
                    )
                if key in seen:
                    raise yaml.YAMLError(
                        f"duplicate key {key!r}, line {key_node.start_mark.line + 1}"
                    )
                seen.add(key)
        return super().construct_mapping(node, deep)


def _as_text(loader, node) -> str:
    return loader.construct_scalar(node)


def _refused(loader, node):
    raise yaml.YAMLError(f"tag {node.tag} is not allowed, line {node.start_mark.line + 1}")


_BoundedLoader.add_constructor("tag:yaml.org,2002:timestamp", _as_text)
# YAML 1.2 reads 1e-4 (no dot) as a number; PyYAML's YAML 1.1 would read it as text.
_BoundedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)
for _tag in ("binary", "set", "omap", "pairs"):
    _BoundedLoader.add_constructor(f"tag:yaml.org,2002:{_tag}", _refused)


def parse_yaml(text: str, where: str, error: type[Exception] = UserFileError):
    """The value of YAML ``text`` (``where`` names it in errors), bounded as the module says."""
    if len(text) > TEXT_LIMIT:
        raise error(f"{where}: larger than the {TEXT_LIMIT} characters allowed")
    try:
        value = yaml.load(text, Loader=_BoundedLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as err:
        raise error(f"{where}: not valid YAML ({_first_line(err)})") from None
    except RecursionError:
        raise error(f"{where}: nested deeper than {DEPTH_LIMIT} levels") from None
    return value


def parse_json(text: str, where: str, error: type[Exception] = UserFileError):
    """The value of JSON ``text``: no duplicate keys, at most :data:`DEPTH_LIMIT` deep."""
    if len(text) > TEXT_LIMIT:
        raise error(f"{where}: larger than the {TEXT_LIMIT} characters allowed")
    try:
        value = json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as err:
        raise error(f"{where}: not valid JSON ({err})") from None
    except ValueError as err:  # a duplicate key
        raise error(f"{where}: {err}") from None
    except RecursionError:  # deeper than the interpreter's stack: deeper than the limit
        raise error(f"{where}: nested deeper than {DEPTH_LIMIT} levels") from None
    if _depth(value) > DEPTH_LIMIT:
        raise error(f"{where}: nested deeper than {DEPTH_LIMIT} levels")
    return value


def _unique_keys(pairs: list) -> dict:
    keys = [key for key, _ in pairs]
    duplicated = sorted({key for key in keys if keys.count(key) > 1})
    if duplicated:
        raise ValueError(f"duplicate key(s) {clip(duplicated)}")
    return dict(pairs)


def _depth(value) -> int:
    """How many lists and mappings deep ``value`` nests (0 for a scalar), without recursion."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        node, level = stack.pop()
        children = (
            node.values() if isinstance(node, dict) else node if isinstance(node, list) else None
        )
        if children is not None:
            deepest = max(deepest, level)
            stack.extend((child, level + 1) for child in children)
    return deepest


def read_yaml(path, error: type[Exception] = UserFileError):
    """The value of the YAML file ``path`` (bounded read and parse, module docstring)."""
    return parse_yaml(read_text(path, error=error), str(path), error)


def read_json(path, error: type[Exception] = UserFileError):
    """The value of the JSON file ``path`` (bounded read and parse, module docstring)."""
    return parse_json(read_text(path, error=error), str(path), error)


def require_type(value, kinds, where: str, expected: str, error: type[Exception] = UserFileError):
    """``value`` if it is an instance of ``kinds`` (a bool is never a number); else
    ``error("<where>: expected <expected>, got <value>")``."""
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        raise error(f"{where}: expected {expected}, got {clip(value)}")
    return value


def _first_line(err: Exception) -> str:
    """PyYAML's problem and where it is (its message spans several lines), or the message."""
    problem, mark = getattr(err, "problem", None), getattr(err, "problem_mark", None)
    if problem and mark:
        return shorten(f"{problem}, line {mark.line + 1} column {mark.column + 1}", 2 * CLIP)
    return shorten(str(err).strip().splitlines()[0], 2 * CLIP)
