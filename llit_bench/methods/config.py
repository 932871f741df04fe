"""Typed method configs: each method's coefficients as a dataclass, parsed strictly from `--set`.

A field's docstring (the string literal after it, as in CleanRL's argument dataclasses) says what it
is and where its default comes from; `field_docs` reads them for `llit-bench methods --show`.
Overrides are checked against the field types before any work starts: an unknown key or a value of
the wrong type is a one-line error listing every valid key with its type.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
import types
import typing
from dataclasses import dataclass
from functools import cache
from typing import Any, ClassVar, Literal, Union

from ..errors import LlitError


@dataclass(frozen=True)
class MethodConfig:
    """A method's coefficients (none for plain fine-tuning). Subclasses add fields."""

    RECORD_DEFAULTS: ClassVar[dict[str, Any]] = {}
    """coefficients added (or whose default changed) after results were recorded, with the value those
    results ran with: a record without the key is read with this value, not today's default"""

    def resolve(self, sequence: str) -> MethodConfig:
        """The config with every "auto" value decided for `sequence`; called once, before training."""
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def field_types(cls) -> dict[str, Any]:
        hints = typing.get_type_hints(cls)
        return {f.name: hints[f.name] for f in dataclasses.fields(cls)}

    @classmethod
    def describe_fields(cls) -> str:
        """`key (type), …` for error messages."""
        return ", ".join(f"{k} ({type_name(t)})" for k, t in cls.field_types().items()) or "none (this method has no coefficients)"

    @classmethod
    def from_overrides(cls, overrides: dict[str, Any], method: str) -> MethodConfig:
        """The defaults with `overrides` applied; a one-line LlitError on an unknown key or a wrong type."""
        types_ = cls.field_types()
        values = {}
        for key, value in overrides.items():
            if key not in types_:
                raise LlitError(f"{method}: unknown coefficient {key!r}; valid keys: {cls.describe_fields()}")
            try:
                values[key] = coerce(value, types_[key])
            except TypeError:
                raise LlitError(
                    f"{method}: {key}={value!r}: expected {type_name(types_[key])}; valid keys: {cls.describe_fields()}"
                ) from None
        return cls(**values)


def coerce(value: Any, tp: Any) -> Any:
    """`value` as type `tp` (float, int, bool, str, Literal, or an Optional of them); TypeError if it is not one."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        for option in typing.get_args(tp):
            try:
                return coerce(value, option)
            except TypeError:
                pass
        raise TypeError(tp)
    if origin is Literal:
        if value in typing.get_args(tp):
            return value
        raise TypeError(tp)
    if tp is type(None):
        if value is None:
            return None
        raise TypeError(tp)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise TypeError(tp)
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise TypeError(tp)
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise TypeError(tp)
    if tp is str:
        if isinstance(value, str):
            return value
        raise TypeError(tp)
    raise TypeError(tp)


def type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        return " | ".join(type_name(t) for t in typing.get_args(tp))
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    return "None" if tp is type(None) else getattr(tp, "__name__", str(tp))


@cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass and of its bases (the nearest class wins)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body
        for node, nxt in zip(body, body[1:]):
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                    docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs
