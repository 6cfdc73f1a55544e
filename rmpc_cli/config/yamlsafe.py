"""Safe, bounded YAML loading (docs/limits.md): every loader failure is one located line.

:func:`load_yaml` refuses, before anything is built, a document nested deeper than
:data:`~rmpc_cli.config.limits.MAX_YAML_DEPTH` (read from the parser's events: the parser does not
recurse, the composer does), one of more than :data:`~rmpc_cli.config.limits.MAX_YAML_NODES` nodes
with aliases expanded (alias bombs), and recursive aliases. Construction is PyYAML's safe
loader, with duplicate keys, unhashable keys and values a tag cannot build (``!!int 'abc'``)
refused as :class:`~rmpc_cli.errors.SpecError` naming the file, line and key.
"""

from __future__ import annotations

from typing import Any

import yaml

from rmpc_cli.config.files import one_line, short
from rmpc_cli.config.limits import MAX_ECHO_CHARS, MAX_YAML_DEPTH, MAX_YAML_NODES
from rmpc_cli.errors import SpecError


class _NodeError(yaml.constructor.ConstructorError):
    """A YAML node could not be constructed; carries the node, to name its key."""

    def __init__(self, node: yaml.Node, problem: str) -> None:
        super().__init__(None, None, problem, node.start_mark)
        self.node = node


def _tag_name(tag: str) -> str:
    prefix = "tag:yaml.org,2002:"
    return "!!" + tag[len(prefix):] if tag.startswith(prefix) else tag


#: The parser: libyaml's where PyYAML has it (its wheels do), 10-20x faster than PyYAML's
#: pure-Python one on a spec; the construction (types, the checks below) stays PyYAML's safe
#: constructor in Python either way, so both build the same values.
_SafeLoader: Any = yaml.CSafeLoader if getattr(yaml, "__with_libyaml__", False) \
    else yaml.SafeLoader


class _UniqueKeyLoader(_SafeLoader):  # type: ignore[misc]
    """Safe loader that rejects duplicate mapping keys (PyYAML silently keeps the last) and
    turns a value its tag cannot build (``!!int 'abc'``) into an error naming the node."""

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, AttributeError, ArithmeticError, LookupError) as exc:
            value = short(node.value) if isinstance(node, yaml.ScalarNode) else "a collection"
            raise _NodeError(node, f"{value} is not a valid {_tag_name(node.tag)} value"
                             f" ({type(exc).__name__})") from None


_MERGE_TAG = "tag:yaml.org,2002:merge"


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: set[Any] = set()
    for key_node, value_node in node.value:
        if key_node.tag == _MERGE_TAG:  # ``<<``: its own message, not the tags' one
            if isinstance(value_node, yaml.ScalarNode):
                raise _NodeError(key_node, f"the YAML merge key '<<' merges mappings; "
                                 f"{short(value_node.value)} is a scalar (write the keys "
                                 "out, or quote '<<' for a key of that name)")
            raise _NodeError(key_node, "the YAML merge key '<<' is not supported (write the "
                             "keys out, or quote '<<' for a key of that name)")
        key = loader.construct_object(key_node)
        try:
            duplicate = key in seen
            seen.add(key)
        except TypeError:
            raise _NodeError(key_node, f"a key must be a plain value, not a "
                             f"{type(key).__name__}") from None
        if duplicate:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {short(key)}", mark
            )
    return loader.construct_mapping(node)


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping
)


def _check_events(text: str, source: str) -> None:
    """Refuse nesting deeper than MAX_YAML_DEPTH or more than MAX_YAML_NODES nodes, from the
    parser's events (the parser does not recurse; composing a deep document would)."""
    depth = 0
    for count, event in enumerate(yaml.parse(text, Loader=_SafeLoader), start=1):
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_YAML_DEPTH:
                line = event.start_mark.line + 1 if event.start_mark else 0
                raise SpecError(f"{source}:{line}: YAML error: nested deeper than "
                                f"{MAX_YAML_DEPTH} levels (the limit)")
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1
        if count > MAX_YAML_NODES:
            line = event.start_mark.line + 1 if event.start_mark else 0
            raise SpecError(f"{source}:{line}: YAML error: more than {MAX_YAML_NODES} nodes "
                            "(the limit)")


def _measure(root: yaml.Node, source: str) -> tuple[dict[int, str], dict[tuple[str, ...], int]]:
    """Count the nodes and the depth of ``root`` with aliases expanded, refusing recursive
    aliases and anything over the limits; return each node's dotted key and each key's line."""
    memo: dict[int, tuple[int, int]] = {}  # id(node) -> (nodes, depth) expanded
    active: set[int] = set()
    keys: dict[int, str] = {}
    lines: dict[tuple[str, ...], int] = {}

    def fail(node: yaml.Node, path: tuple[str, ...], what: str) -> SpecError:
        key = ".".join(path) or "(top level)"
        return SpecError(f"{source}:{node.start_mark.line + 1}: {key}: {what}")

    def visit(node: yaml.Node, path: tuple[str, ...], level: int) -> tuple[int, int]:
        nid = id(node)
        keys.setdefault(nid, ".".join(path) or "(top level)")
        if nid in active:
            raise fail(node, path, "recursive alias (an anchor used inside itself)")
        if nid in memo:
            nodes, depth = memo[nid]
        elif isinstance(node, yaml.ScalarNode):
            nodes, depth = 1, 0
        else:
            active.add(nid)
            nodes, depth = 1, 0
            children: list[tuple[yaml.Node, tuple[str, ...]]] = []
            if isinstance(node, yaml.MappingNode):
                for key_node, value_node in node.value:
                    sub = (*path, str(key_node.value) if isinstance(key_node, yaml.ScalarNode)
                           else "?")
                    lines.setdefault(sub, key_node.start_mark.line + 1)
                    children += [(key_node, sub), (value_node, sub)]
            else:
                children = [(child, (*path, str(i))) for i, child in enumerate(node.value)]
            for child, sub in children:
                n, d = visit(child, sub, level + 1)
                nodes += n
                depth = max(depth, d + 1)
                if nodes > MAX_YAML_NODES:
                    raise fail(node, path, f"more than {MAX_YAML_NODES} YAML nodes with aliases"
                               " expanded (the limit)")
            active.discard(nid)
            memo[nid] = (nodes, depth)
        if level + depth > MAX_YAML_DEPTH:
            raise fail(node, path, f"nested deeper than {MAX_YAML_DEPTH} levels with aliases "
                       "expanded (the limit)")
        return nodes, depth

    visit(root, (), 0)
    return keys, lines


def load_yaml(text: str, source: str) -> tuple[Any, dict[tuple[str, ...], int]]:
    """Parse YAML text safely within the limits: ``(value, line of each key path)``.

    Raises
    ------
    SpecError
        One line: a syntax error (file:line:column), a tag that builds objects, a value its
        tag cannot build, a duplicate or unhashable key, a recursive alias, or a document
        over :data:`~rmpc_cli.config.limits.MAX_YAML_NODES` /
        :data:`~rmpc_cli.config.limits.MAX_YAML_DEPTH`.
    """
    keys: dict[int, str] = {}
    try:
        _check_events(text, source)
        loader = _UniqueKeyLoader(text)
        try:
            node = loader.get_single_node()
            if node is None:
                return None, {}
            keys, lines = _measure(node, source)
            data = loader.construct_document(node)
        finally:
            loader.dispose()
    except _NodeError as exc:
        mark = exc.problem_mark
        line = f":{mark.line + 1}" if mark else ""
        raise SpecError(f"{source}{line}: {keys.get(id(exc.node), '(top level)')}: "
                        f"{exc.problem}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        if "maximum nesting depth" in str(exc.problem):  # libyaml's own limit, scanning ahead
            at = mark.line + 1 if mark else 0
            raise SpecError(f"{source}:{at}: YAML error: nested deeper than "
                            f"{MAX_YAML_DEPTH} levels (the limit)") from None
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
        what = one_line(str(exc.problem or exc.context or "invalid YAML"), 4 * MAX_ECHO_CHARS)
        if "could not determine a constructor" in str(exc):
            what = f"{what} (only plain YAML is allowed: tags that build objects are refused)"
        raise SpecError(f"{where}: YAML error: {what}") from None
    except yaml.YAMLError as exc:  # a reader error: its first line says what and where
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SpecError(f"{source}: YAML error: {one_line(first, 4 * MAX_ECHO_CHARS)}"
                        ) from None
    except RecursionError:  # never expected within the depth limit; still bad input
        raise SpecError(f"{source}: YAML error: nested too deeply") from None
    return data, lines
