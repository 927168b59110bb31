"""One config mechanism: frozen dataclasses with a help string per field.

Each component declares ``@dataclass(frozen=True) class XConfig`` whose fields are made with
:func:`param` (default + one-line help with the unit). From it come, with no hand-written
duplicates: construction from a dict that rejects unknown keys (:func:`from_dict`), the JSON
written beside every result (:func:`to_dict`), and the CLI flags (:func:`add_arguments` /
:func:`from_args`), so the library and the command line cannot drift apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from toolkit.core.errors import ConfigError

T = TypeVar("T")


def param(default: Any, help: str, valid: str | None = None, was: tuple[str, ...] = ()) -> Any:
    """A dataclass field with a default, a help line (shown by ``--help``) and, for numbers,
    the valid range ``valid`` (``"> 0"``, ``">= 1"``, ``"[0, 1)"``, ...; each element of a
    tuple). A float field must be finite. :func:`from_dict` checks every field; a class's
    ``__post_init__`` calls :func:`check_fields` so that direct construction is checked too.

    ``was``: the field's former names. Stored configs that use one still load, and each is a
    second spelling of the same flag (one argparse option, so the two cannot disagree).
    """
    if isinstance(default, (list, dict, set)):
        raise TypeError("use a tuple (immutable) for sequence defaults")
    metadata: dict[str, Any] = {"help": help, "was": tuple(was)}
    if valid is not None:
        metadata["valid"] = Range.parse(valid)
    return dataclasses.field(default=default, metadata=metadata)


class FieldError(ConfigError):
    """A field's value is invalid. ``str()`` names the field as ``Class.field`` (the library's
    spelling); :func:`from_args` re-raises it naming the command-line flag instead."""

    def __init__(self, owner: str, name: str, problem: str, flag: str | None = None) -> None:
        self.owner, self.name, self.problem, self.flag = owner, name, problem, flag
        where = flag if flag else f"{owner}.{name}" if owner else name
        super().__init__(f"{where} {problem}")

    def for_flag(self, flag: str) -> FieldError:
        return FieldError(self.owner, self.name, self.problem, flag)


_BOUND = r"\s*(-?(?:inf|[0-9.]+(?:e-?[0-9]+)?))\s*"


@dataclasses.dataclass(frozen=True)
class Range:
    """A numeric range: ``low``/``high`` (None: unbounded) and whether each end is included."""

    low: float | None = None
    high: float | None = None
    low_closed: bool = True
    high_closed: bool = True

    @staticmethod
    def parse(text: str) -> Range:
        text = text.strip()
        m = re.fullmatch(r"(>=|>|<=|<)" + _BOUND, text)
        if m:
            op, bound = m.group(1), float(m.group(2))
            if op.startswith(">"):
                return Range(low=bound, low_closed=op == ">=")
            return Range(high=bound, high_closed=op == "<=")
        m = re.fullmatch(r"([\[(])" + _BOUND + "," + _BOUND + r"([\])])", text)
        if m:
            return Range(float(m.group(2)), float(m.group(3)), m.group(1) == "[", m.group(4) == "]")
        raise ValueError(f"not a range: {text!r} (use '> 0', '>= 1', '[0, 1)', ...)")

    def __contains__(self, value: float) -> bool:
        if self.low is not None and not (
            value >= self.low if self.low_closed else value > self.low
        ):
            return False
        return self.high is None or (value <= self.high if self.high_closed else value < self.high)

    def __str__(self) -> str:
        def num(x: float) -> str:
            return str(int(x)) if float(x).is_integer() else repr(x)

        if self.low is not None and self.high is not None:
            left, right = "[" if self.low_closed else "(", "]" if self.high_closed else ")"
            return f"in {left}{num(self.low)}, {num(self.high)}{right}"
        if self.low is not None:
            return f"{'>=' if self.low_closed else '>'} {num(self.low)}"
        if self.high is not None:
            return f"{'<=' if self.high_closed else '<'} {num(self.high)}"
        return "any"


def _elem_type(tp: Any) -> Any:
    """The number type of a field (int/float), of a tuple's elements, or None."""
    tp, _ = _strip_optional(tp)
    if get_origin(tp) is tuple:
        args = [a for a in get_args(tp) if a is not Ellipsis]
        return args[0] if args and all(a is args[0] for a in args) else None
    return tp if tp in (int, float) else None


def _problem(elem: Any, valid: Range | None, value: Any) -> str | None:
    """What is wrong with one number, or None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None  # (a type problem: _coerce's)
    kind = "an integer" if elem is int else "a number"
    if elem is float and not math.isfinite(value):
        return f"must be a finite number{' ' + str(valid) if valid else ''} (got {value})"
    if valid is not None and value not in valid:
        return f"must be {kind} {valid} (got {value})"
    return None


def check_value(cls: type, name: str, value: Any) -> None:
    """Raise :class:`FieldError` when ``value`` is outside field ``name``'s valid range."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]  # type: ignore[arg-type]
    elem = _elem_type(_hints(cls)[name])
    if elem is None or value is None:
        return
    valid = f.metadata.get("valid")
    items = value if isinstance(value, (tuple, list)) else (value,)
    for item in items:
        problem = _problem(elem, valid, item)
        if problem:
            if isinstance(value, (tuple, list)):
                problem = problem.replace("must be", "values must each be", 1)
            raise FieldError(cls.__name__, name, problem)


def check_fields(obj: Any) -> None:
    """Check every field of a config object against its type's and ``valid`` range (a
    ``__post_init__`` calls this first)."""
    for f in dataclasses.fields(obj):
        check_value(type(obj), f.name, getattr(obj, f.name))


def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _coerce(name: str, tp: Any, value: Any) -> Any:
    """Convert JSON-ish values (lists, strings) to the field's declared type."""
    tp, optional = _strip_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"option {name!r} may not be None")
    if _is_dataclass_type(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"option {name!r} expects a mapping, got {value!r}")
        return from_dict(tp, value)
    origin = get_origin(tp)
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"option {name!r} must be one of {list(get_args(tp))}, got {value!r}")
        return value
    if origin is tuple:
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
            raise ConfigError(f"option {name!r} expects a sequence, got {value!r}")
        args = get_args(tp)
        items = list(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(name, args[0], v) for v in items)
        if len(items) != len(args):
            raise ConfigError(f"option {name!r} expects {len(args)} values, got {items!r}")
        return tuple(_coerce(name, a, v) for a, v in zip(args, items))
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"option {name!r} expects true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
            raise ConfigError(f"option {name!r} expects an integer, got {value!r}")
        if name == "seed" and value < 0:  # numpy's SeedSequence takes no negative seed
            raise FieldError("", name, f"must be an integer >= 0 (got {value!r})")
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"option {name!r} expects a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"option {name!r} expects a string, got {value!r}")
        return value
    if tp is Path:
        return Path(value)
    return value


def from_dict(cls: type[T], data: Mapping[str, Any] | None = None, **overrides: Any) -> T:
    """Build ``cls`` from a mapping; unknown keys raise :class:`ConfigError` listing valid ones."""
    if not _is_dataclass_type(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    merged = _renamed(cls, {**(data or {}), **overrides})
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]  # type: ignore[arg-type]
    unknown = sorted(set(merged) - set(names))
    if unknown:
        raise ConfigError(
            f"unknown option(s) {unknown} for {cls.__name__}; valid options: {sorted(names)}"
        )
    try:
        kwargs = {k: _coerce(k, hints[k], v) for k, v in merged.items()}
    except FieldError as exc:
        raise FieldError(cls.__name__, exc.name, exc.problem) from None
    for k, v in kwargs.items():
        check_value(cls, k, v)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{cls.__name__}: {exc}") from exc


def _renamed(cls: type, merged: dict[str, Any]) -> dict[str, Any]:
    """Former field names (``param(was=...)``) under their current name; both spellings
    with different values are refused."""
    out = dict(merged)
    for f in dataclasses.fields(cls):
        for old in f.metadata.get("was", ()):
            if old not in out:
                continue
            value = out.pop(old)
            if f.name in out and out[f.name] != value:
                raise ConfigError(
                    f"{cls.__name__}: {old!r} is the former name of {f.name!r}; they disagree "
                    f"({value!r} vs {out[f.name]!r}), give one of them"
                )
            out[f.name] = value
    return out


def replace(obj: T, **changes: Any) -> T:
    """``dataclasses.replace`` with the same key checking and coercion as :func:`from_dict`."""
    return from_dict(type(obj), {**to_dict(obj, recurse=False), **changes})


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_dict(value)
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


def to_dict(obj: Any, recurse: bool = True) -> dict[str, Any]:
    """The config as plain JSON-serialisable values (tuples become lists)."""
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        out[f.name] = _plain(value) if recurse else value
    return out


def key_dict(obj: Any, late: Iterable[str]) -> dict[str, Any]:
    """:func:`to_dict` as run-folder keys hold it: the fields named in ``late`` (added after
    such keys were first written) left out while they hold their defaults, so those keys stay
    as they were and the folders still resume."""
    late = set(late)
    out = to_dict(obj)
    for f in dataclasses.fields(obj):
        if f.name in late and getattr(obj, f.name) == f.default:
            del out[f.name]
    return out


def _flag(prefix: str, name: str) -> str:
    return "--" + (prefix + name).replace("_", "-")


def add_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    prefix: str = "",
    exclude: Iterable[str] = (),
) -> None:
    """Add one ``--flag`` per field of ``cls`` (nested dataclasses get ``<field>-`` prefixes).

    Defaults are left as ``None`` so that :func:`from_args` only overrides what the user set.
    """
    skip = set(exclude)
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.init:
            continue
        tp, _ = _strip_optional(hints[f.name])
        help_text = f.metadata.get("help", "")
        if _is_dataclass_type(tp):
            add_arguments(parser, tp, prefix=f"{prefix}{f.name}_")
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        flags = [_flag(prefix, name) for name in (f.name, *f.metadata.get("was", ()))]
        dest = (prefix + f.name).replace("-", "_")
        origin = get_origin(tp)
        # argparse %-formats help strings: a literal "%" ("10%") must be doubled.
        valid = f.metadata.get("valid")
        rule = f"{valid}; " if valid is not None else ""
        shown = f"{help_text} ({rule}default: {_plain(default)})".replace("%", "%%")
        if tp is bool:
            parser.add_argument(
                *flags, dest=dest, action=argparse.BooleanOptionalAction, default=None, help=shown
            )
        elif origin is Literal:
            parser.add_argument(
                *flags, dest=dest, choices=list(get_args(tp)), default=None, help=shown
            )
        elif origin is tuple:
            args = get_args(tp)
            elem = args[0]
            nargs: Any = "+" if (len(args) == 2 and args[1] is Ellipsis) else len(args)
            parser.add_argument(*flags, dest=dest, type=elem, nargs=nargs, default=None, help=shown)
        elif tp in (int, float, str, Path):
            parser.add_argument(*flags, dest=dest, type=tp, default=None, help=shown)


def from_args(cls: type[T], args: argparse.Namespace, *, prefix: str = "", base: Any = None) -> T:
    """Build ``cls`` from parsed flags (see :func:`add_arguments`), on top of ``base``."""
    hints = _hints(cls)
    values = to_dict(base, recurse=False) if base is not None else {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not f.init:
            continue
        tp, _ = _strip_optional(hints[f.name])
        if _is_dataclass_type(tp):
            sub_base = values.get(f.name)
            if sub_base is None and f.default_factory is not dataclasses.MISSING:
                sub_base = f.default_factory()  # the owner's default, not the nested class's
            values[f.name] = from_args(tp, args, prefix=f"{prefix}{f.name}_", base=sub_base)
            continue
        dest = (prefix + f.name).replace("-", "_")
        value = getattr(args, dest, None)
        if value is not None:
            values[f.name] = value
    try:
        return from_dict(cls, values)
    except FieldError as exc:  # name the flag the user typed, not the library's field
        dest = (prefix + exc.name).replace("-", "_")
        if exc.flag is None and exc.owner == cls.__name__ and hasattr(args, dest):
            fields = dataclasses.fields(cls)  # type: ignore[arg-type]
            was = next(f.metadata.get("was", ()) for f in fields if f.name == exc.name)
            spelled = " / ".join(_flag(prefix, name) for name in (exc.name, *was))
            raise exc.for_flag(spelled) from None
        raise


def given(cls: type, args: argparse.Namespace, *, prefix: str = "") -> dict[str, str]:
    """The fields of ``cls`` the user set on the command line (see :func:`add_arguments`):
    dotted field path (``wfm.fusion.evidence``) -> the flag (``--wfm-fusion-evidence``)."""
    hints = _hints(cls)
    out: dict[str, str] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, _ = _strip_optional(hints[f.name])
        if _is_dataclass_type(tp):
            inner = given(tp, args, prefix=f"{prefix}{f.name}_")
            out.update({f"{f.name}.{k}": v for k, v in inner.items()})
        elif getattr(args, (prefix + f.name).replace("-", "_"), None) is not None:
            out[f.name] = _flag(prefix, f.name)
    return out


def number_in(valid: str, kind: type = int) -> Callable[[str], Any]:
    """An argparse ``type=`` for a hand-written flag: ``kind`` parsed and checked against the
    range ``valid`` (the :func:`param` syntax), so ``--workers -1`` is one line naming it."""
    allowed = Range.parse(valid)

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if (isinstance(value, float) and not math.isfinite(value)) or value not in allowed:
            name = "an integer" if kind is int else "a finite number"
            raise argparse.ArgumentTypeError(f"must be {name} {allowed} (got {text})")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its own messages
    return parse
