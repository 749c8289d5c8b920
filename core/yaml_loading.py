"""Safe YAML loading for config files: what a config never needs is an error, found fast.

:func:`load_yaml` reads one YAML document with PyYAML's *safe* constructors
(no ``!!python/...`` tags) and refuses, with the line of the problem:

- a **duplicate key** in any mapping, at any depth (PyYAML would silently
  keep the last one): ``duplicate key 'missions' (first at line 2)``. A key
  given next to a merge (``<<: *base``) still overrides the merged one, as
  YAML wants;
- a document that is **too big once its aliases are expanded** (the
  "billion laughs" alias bomb), nested too deep, or an alias inside the node
  it names (a recursive structure). The rule, checked on the parser's event
  stream *before* any node is built, so that refusing costs no more than
  reading ``MAX_NODES`` events: counting every alias as a full copy of the
  node it names, the document may hold at most :data:`MAX_NODES` values
  (scalars, lists and mappings, keys included), :data:`MAX_TEXT` characters
  of scalar text, and :data:`MAX_DEPTH` levels of nesting. That is what the
  data would be if written out without aliases, and far more than any config
  needs; everything after loading (``--set``, deep copies, validation, error
  messages, the resolved ``config.yaml``) works on the expanded data, so the
  bound protects all of it;
- a value its tag cannot read (``!!int foo``, ``!!timestamp x``, an integer of
  more than 4300 digits).

Every problem is a :class:`YamlProblem` (line, message); callers add the file
name. :func:`show` is the short, YAML-spelled rendering of a user's value
used in every error message (``true``, ``null``, ``'a long str…``).
"""

from __future__ import annotations

import builtins
import math
import reprlib
from typing import Any

import yaml
from yaml.nodes import MappingNode, ScalarNode, SequenceNode

#: Values (scalars, lists, mappings, keys included) a document may expand to.
MAX_NODES = 100_000
#: Characters of scalar text a document may expand to (4 MiB).
MAX_TEXT = 4 * 2**20
#: Levels of nesting, aliases expanded.
MAX_DEPTH = 100
#: Longest rendering of a user's value in an error message.
SHOW_LIMIT = 80

_MERGE_TAG = "tag:yaml.org,2002:merge"
_TAG_PREFIX = "tag:yaml.org,2002:"


class YamlProblem(Exception):
    """One problem in a YAML text: ``line`` (1-based, or ``None``) and what is wrong."""

    def __init__(self, line: int | None, message: str) -> None:
        self.line = line
        self.message = message
        super().__init__(message if line is None else f"{line}: {message}")


# -- short renderings of user values ---------------------------------------------


def cut(text: str, limit: int = SHOW_LIMIT) -> str:
    """``text`` cut to ``limit`` characters, the last one an ellipsis when cut."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


class _ShortRepr(reprlib.Repr):
    """reprlib's bounded repr (never renders more than a few items of anything),
    with YAML's spelling of booleans, null and the special floats."""

    def __init__(self) -> None:
        super().__init__()
        self.maxlevel = 3
        self.maxlist = self.maxtuple = self.maxset = self.maxfrozenset = self.maxdict = 8
        self.maxstring = self.maxlong = self.maxother = SHOW_LIMIT + 2
        self.fillvalue = "…"

    def repr_bool(self, x: bool, level: int) -> str:
        return "true" if x else "false"

    def repr_NoneType(self, x: None, level: int) -> str:  # noqa: N802 (reprlib's naming)
        return "null"

    def repr_float(self, x: float, level: int) -> str:
        if math.isnan(x):
            return ".nan"
        if math.isinf(x):
            return ".inf" if x > 0 else "-.inf"
        return builtins.repr(x)

    def repr_int(self, x: int, level: int) -> str:
        try:
            return cut(builtins.repr(x), self.maxlong)
        except ValueError:  # more digits than Python converts to text
            return f"<an integer of about {int(x.bit_length() * math.log10(2))} digits>"

    def repr_str(self, x: str, level: int) -> str:
        return cut(builtins.repr(x[: self.maxstring]), self.maxstring)


_SHORT = _ShortRepr()


def show(value: Any, limit: int = SHOW_LIMIT) -> str:
    """A user's value for an error message: YAML spelling, at most ``limit`` characters.

    Bounded work whatever the value: a list of a million items or a string of
    a megabyte is rendered from its first few items or characters only.
    """
    try:
        text = _SHORT.repr(value)
    except Exception:  # an exotic object from the Python API: its type will do
        text = f"<{type(value).__name__}>"
    return cut(text, limit)


# -- the loader --------------------------------------------------------------------


def _tag(node: Any) -> str:
    tag = node.tag or ""
    return "!!" + tag[len(_TAG_PREFIX) :] if tag.startswith(_TAG_PREFIX) else tag


class _Guards:
    """Mixed into a PyYAML safe loader: duplicate keys and unreadable values are problems."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, MappingNode):
            self._check_duplicate_keys(node)
        return super().construct_mapping(node, deep=deep)  # type: ignore[misc]

    def construct_sequence(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, SequenceNode):
            parents = self.__dict__.setdefault("_parents", {})
            for i, child in enumerate(node.value):
                parents.setdefault(child, (node, i))
        return super().construct_sequence(node, deep=deep)  # type: ignore[misc]

    def _key_path(self, node: Any) -> str:
        """``world.params.height``: where ``node`` sits, as far as construction has seen."""
        parents = self.__dict__.get("_parents", {})
        parts: list[str] = []
        while node in parents and len(parts) < MAX_DEPTH:
            node, key = parents[node]
            parts.append(cut(str(key)))
        return cut(".".join(reversed(parts)))

    def _check_duplicate_keys(self, node: MappingNode) -> None:
        # Checked once per node, before flatten_mapping() folds merged keys into
        # node.value (a merged key overridden here is no duplicate).
        checked = self.__dict__.setdefault("_checked_nodes", set())
        if node in checked:
            return
        checked.add(node)
        parents = self.__dict__.setdefault("_parents", {})
        seen: dict[Any, int] = {}
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE_TAG:
                merged = value_node.value if isinstance(value_node, SequenceNode) else [value_node]
                for sub in merged:
                    if isinstance(sub, MappingNode):
                        self._check_duplicate_keys(sub)
                continue
            if not isinstance(key_node, ScalarNode):
                continue  # a list or mapping as a key: construct_mapping refuses it
            key = self.construct_object(key_node)
            parents.setdefault(value_node, (node, key))
            line = key_node.start_mark.line + 1
            try:
                first = seen.get(key)
            except TypeError:
                continue
            if first is not None:
                raise YamlProblem(line, f"duplicate key {show(key)} (first at line {first})")
            seen[key] = line

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)  # type: ignore[misc]
        except (yaml.YAMLError, YamlProblem):
            raise
        except (ValueError, TypeError, AttributeError, OverflowError, KeyError) as exc:
            # The constructors of !!int, !!float, !!timestamp, ... assume
            # well-formed text (an explicit tag on bad text breaks them), and
            # Python reads integers of at most 4300 digits.
            value = node.value if isinstance(node, ScalarNode) else ""
            if _tag(node) == "!!int" and "Exceeds the limit" in str(exc):
                digits = sum(ch.isdigit() for ch in value)
                msg = f"an integer of {digits} digits is not read (at most 4300)"
            else:
                msg = f"invalid {_tag(node)} value {show(value)}"
            where = self._key_path(node)
            raise YamlProblem(
                node.start_mark.line + 1, f"{where}: {msg}" if where else msg
            ) from None


class _CLoader(_Guards, yaml.CSafeLoader if hasattr(yaml, "CSafeLoader") else yaml.SafeLoader):
    """libyaml's parser and composer (fast), PyYAML's safe constructors."""


class _PureLoader(_Guards, yaml.SafeLoader):
    """The pure-Python loader: used where PyYAML was built without libyaml."""


def _scan(text: str, loader: type) -> None:
    """Refuse a document whose expansion breaks the bounds, from its events alone.

    Per collection on the stack, its subtree's values, characters and depth so
    far (depth counts lists and mappings: a scalar has 0), and where its
    current child sits (for the message); per anchor, the totals of the node
    it names, which each alias adds again. Nothing is built, so an alias bomb
    is refused after reading its few hundred events.
    """
    nodes = chars = 0
    # Frames: [values, characters, depth, is a mapping, children seen, last key].
    stack: list[list[Any]] = []
    sizes: dict[str, tuple[int, int, int]] = {}
    open_anchors: list[str | None] = []

    def problem(event: Any, message: str) -> YamlProblem:
        parts = [str(f[5]) if f[3] else str(f[4] - 1) for f in stack]
        where = cut(".".join(cut(p, 40) for p in parts), SHOW_LIMIT)
        return YamlProblem(event.start_mark.line + 1, f"{where}: {message}" if where else message)

    def child(event: Any) -> None:
        """A new child of the innermost collection begins with ``event``."""
        if stack:
            top = stack[-1]
            if top[3] and top[4] % 2 == 0:  # a mapping's key
                top[5] = event.value if isinstance(event, yaml.ScalarEvent) else "?"
            top[4] += 1

    def add(n: int, c: int, d: int, event: Any, via_alias: bool) -> None:
        nonlocal nodes, chars
        nodes += n
        chars += c
        what = "its aliases expand to" if via_alias else "it holds"
        if nodes > MAX_NODES:
            raise problem(event, f"YAML document too large: {what} more than {MAX_NODES} values")
        if chars > MAX_TEXT:
            raise problem(
                event, f"YAML document too large: {what} more than {MAX_TEXT} characters of text"
            )
        if len(stack) + d > MAX_DEPTH:
            raise problem(event, f"YAML nested deeper than {MAX_DEPTH} levels")

    def into_parent(n: int, c: int, d: int) -> None:
        if stack:
            top = stack[-1]
            top[0] += n
            top[1] += c
            top[2] = max(top[2], d + 1)

    for event in yaml.parse(text, Loader=loader):
        if isinstance(event, yaml.CollectionStartEvent):
            child(event)
            add(1, 0, 1, event, False)
            stack.append([1, 0, 1, isinstance(event, yaml.MappingStartEvent), 0, ""])
            open_anchors.append(event.anchor)
        elif isinstance(event, yaml.CollectionEndEvent):
            n, c, d = stack.pop()[:3]
            anchor = open_anchors.pop()
            if anchor is not None:
                sizes[anchor] = (n, c, d)
            into_parent(n, c, d)
        elif isinstance(event, yaml.ScalarEvent):
            child(event)
            c = len(event.value)
            add(1, c, 0, event, False)
            if event.anchor is not None:
                sizes[event.anchor] = (1, c, 0)
            into_parent(1, c, 0)
        elif isinstance(event, yaml.AliasEvent):
            child(event)
            if event.anchor in open_anchors:
                raise problem(
                    event,
                    f"YAML alias *{cut(event.anchor, 40)} is inside the node it names "
                    "(a recursive structure)",
                )
            if event.anchor in sizes:  # else an undefined alias: the composer says so
                n, c, d = sizes[event.anchor]
                add(n, c, d, event, True)
                into_parent(n, c, d)


def _problem_text(exc: yaml.YAMLError) -> str:
    problem = getattr(exc, "problem", None)
    context = getattr(exc, "context", None)
    if isinstance(exc, yaml.constructor.ConstructorError) and str(problem).startswith(
        "could not determine a constructor for the tag"
    ):
        # "could not determine a constructor for the tag '...'"
        tag = problem.rsplit(" ", 1)[-1].strip("'")
        if tag.startswith(_TAG_PREFIX):
            tag = "!!" + tag[len(_TAG_PREFIX) :]
        return f"YAML tag {cut(tag, 60)} is not allowed (only plain YAML values are read)"
    if not problem:
        return "YAML syntax error: " + cut(str(exc).splitlines()[0], 120)
    if context and not context.startswith("while"):
        problem = f"{context}, {problem}"
    return "YAML syntax error: " + cut(problem, 120)


def load_yaml(text: str, *, pure: bool = False) -> Any:
    """The data of one YAML document, or a :class:`YamlProblem` (see the module's rules).

    ``pure`` uses the pure-Python parser even where libyaml is available (tests).
    """
    loader = _PureLoader if pure else _CLoader
    try:
        _scan(text, loader)
        instance = loader(text)
        try:
            return instance.get_single_data()
        finally:
            instance.dispose()
    except YamlProblem:
        raise
    except yaml.reader.ReaderError as exc:  # a control character: it has a position only
        line = text.count("\n", 0, exc.position) + 1 if isinstance(exc.position, int) else None
        raise YamlProblem(
            line, "YAML syntax error: " + cut(str(exc).splitlines()[0], 120)
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        raise YamlProblem(mark.line + 1 if mark else None, _problem_text(exc)) from None
    except (ValueError, TypeError, AttributeError, OverflowError, RecursionError) as exc:
        # Not expected past the guards above; still a bad input, never a traceback.
        raise YamlProblem(None, f"cannot read YAML: {cut(str(exc), 120)}") from None
