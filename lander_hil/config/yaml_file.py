"""Reading a user's YAML file (flight file, parameter set) so that bad input is one readable line.

Flight files and parameter sets are small, hand-written mappings, so this reader refuses what
only a broken or hostile file contains, before it can cost memory or time:

* more than `MAX_FILE_BYTES` (a flight file is about 1 kB);
* bytes that are not UTF-8 text (say where);
* YAML aliases (`*name`, and `<<: *name` merges): a 600-byte "billion laughs" file expands to
  hundreds of MB; anchors alone are harmless, reusing them is what is refused;
* a key given twice in one mapping (PyYAML keeps the last silently: a setting edited in one
  place and overridden by a forgotten copy below it);
* an empty document (a file that is empty or only comments would otherwise fly on defaults).

`clip()` shortens any quoted value to `MAX_QUOTED_CHARS`, so an error message stays one line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

#: Largest file accepted (bytes).
MAX_FILE_BYTES = 1 << 20
#: Longest quoted value in an error message (characters).
MAX_QUOTED_CHARS = 80


class YamlFileError(ValueError):
    """A file that cannot be read as a small YAML document; the message names the file and why."""


def shorten(text: str, limit: int = MAX_QUOTED_CHARS) -> str:
    """`text` on one line, cut to `limit` characters with the full length said."""
    text = text.replace("\n", "\\n")
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"


def clip(value: object, limit: int = MAX_QUOTED_CHARS) -> str:
    """repr(value) for a message: one line, at most `limit` characters (and the full length said)."""
    return shorten(repr(value), limit)


class _NoAliasLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses aliases, so a document is never larger than its text."""

    def compose_node(self, parent: Any, index: Any) -> Any:  # noqa: ANN401 - PyYAML's own signature
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, f"YAML aliases (*{event.anchor}) are not accepted here: write the value out",
                event.start_mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:  # noqa: ANN401 - PyYAML's own signature
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, Any] = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:            # an unhashable key: PyYAML's own error says so
                    break
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"key {clip(key)} is given twice (first at line {first.line + 1}): keep one",
                        key_node.start_mark)
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


def _one_line(exc: yaml.YAMLError) -> str:
    """PyYAML's error without its multi-line source excerpt: 'problem at line L, column C'."""
    problem = getattr(exc, "problem", None)
    mark = getattr(exc, "problem_mark", None)
    if problem is None:
        return " ".join(str(exc).split())[:200]
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    context = getattr(exc, "context", None)
    return f"{context + ': ' if context else ''}{problem}{where}"


def load_yaml_file(path: str | Path, what: str) -> Any:  # noqa: ANN401 - any YAML document
    """The YAML document in `path`; `what` names the file kind in messages ('flight file')."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise YamlFileError(f"{p}: {size} bytes is too large for a {what} (at most {MAX_FILE_BYTES})")
        raw = p.read_bytes()
    except OSError as exc:
        raise YamlFileError(f"cannot read {what} {p}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise YamlFileError(f"{p}: not UTF-8 text (byte 0x{raw[exc.start]:02x} on line {line}); "
                            f"save the {what} as UTF-8") from None
    try:
        doc = yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise YamlFileError(f"{p}: not valid YAML: {_one_line(exc)}") from None
    except RecursionError:
        raise YamlFileError(f"{p}: nested too deeply to be a {what}") from None
    if doc is None:
        raise YamlFileError(f"{p}: the {what} is empty (or only comments): nothing to check, so nothing is flown")
    return doc
