"""Reading YAML files with one-line errors (file, line, what is wrong).

Documents are read with PyYAML's safe loader, limited to :data:`MAX_NODES` nodes counted
with every alias expanded, so a "billion laughs" document (nested aliases) is refused
after composing its few dozen nodes instead of being expanded by whoever walks it.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from moldsim.errors import ConfigError

#: Largest document, in nodes with aliases expanded (a scene has a few hundred).
MAX_NODES = 100_000


class _LimitedLoader(yaml.SafeLoader):
    def compose_document(self):
        node = super().compose_document()
        _check_expanded_size(node)
        return node


def _check_expanded_size(root) -> None:
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def size(node) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in open_nodes:
            raise ConfigError("an alias refers to a node that contains it (recursive alias)")
        open_nodes.add(key)
        n = 1
        if isinstance(node, yaml.SequenceNode):
            n += sum(size(c) for c in node.value)
        elif isinstance(node, yaml.MappingNode):
            n += sum(size(k) + size(v) for k, v in node.value)
        open_nodes.discard(key)
        if n > MAX_NODES:
            raise ConfigError(f"more than {MAX_NODES} values once its aliases are expanded (nested aliases?)")
        sizes[key] = n
        return n

    size(root)


def load_yaml_text(text: str, source: str):
    """Parse YAML text; :class:`ConfigError` naming ``source`` (and the line) if it is not
    valid YAML, nests too deeply or expands beyond :data:`MAX_NODES` nodes."""
    try:
        return yaml.load(text, Loader=_LimitedLoader)  # noqa: S506 (a SafeLoader)
    except ConfigError as exc:
        raise ConfigError(f"{source}: refused: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{source}: refused: nested too deeply") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{source}{where}: not valid YAML ({getattr(exc, 'problem', None) or exc})") from None


def read_yaml(path: str | Path, what: str = "file"):
    """Parse a YAML file; :class:`ConfigError` naming the file (and the line) if it
    cannot be read or parsed. ``what`` names the kind of file in the message."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: {what} is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset "
                          f"{exc.start})") from None
    return load_yaml_text(text, str(path))
