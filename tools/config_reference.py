"""The experiment config's key reference, generated from the loader's own models: ``docs/config-reference.md``.

Every key the loader (:mod:`ground_station.config`) takes, with its type, bounds, default and meaning
(the attribute's docstring), section by section; the free-form mappings (``controller.uav``,
``controller.mpc``, ``ftcc.supervisor``, ``ftcc.collision.*_settings``) with the keys of the settings
dataclass each becomes (:func:`ground_station.config.settings_sections`). Generated, so it cannot drift
from the code: ``tests/unit/test_config_reference.py`` fails when the file is not what this prints.

    python -m tools.config_reference            # print it
    python -m tools.config_reference --write    # write docs/config-reference.md
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import re
import sys
import textwrap
import types
import typing
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import annotated_types
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from ground_station.config import ExperimentConfig, settings_sections

DOC = Path(__file__).resolve().parents[1] / "docs" / "config-reference.md"

Row = tuple[str, str, str, str]  # key, type, default, meaning


def attribute_docs(cls: type) -> dict[str, str]:
    """The docstrings written under a class's attributes (``x: float = 1.0`` then ``\"\"\"…\"\"\"``), its
    bases' included: what Python keeps nowhere at run time, read from the source."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        docs.update(listed_docs(klass.__doc__ or "") if klass.__module__.startswith("ground_station") else {})
        if klass.__module__ in ("builtins", "typing") or klass.__module__.startswith("pydantic"):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for prev, node in itertools.pairwise(body):
            if (
                isinstance(prev, ast.AnnAssign)
                and isinstance(prev.target, ast.Name)
                and isinstance(node, ast.Expr)
                and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)
            ):
                docs[prev.target.id] = node.value.value
    return docs


# where a key's description starts in a class docstring: at a line's start (a list item, ``- ``x``:``)
# or after a semicolon (``x``: …; ``y``: …), one or more keys, then a colon
_KEYS_START = re.compile(
    r"(?:^|(?<=;))[ \t]*(?:- )?(?P<names>(?:``\w+``(?:\s+\([^)]*\))?(?:, | and | or )?)+):\s", re.M
)


def listed_docs(doc: str) -> dict[str, str]:
    """Keys described in a class docstring, as a list (``- ``horizon``: prediction horizon …``) or in a
    sentence (``gamma_hat``: severe threshold; ``hysteresis``: …); several keys before one colon share
    the text, which ends at the next key or paragraph."""
    out: dict[str, str] = {}
    for m in re.finditer(r"^:param (\w+): (.*(?:\n(?!:|\n).*)*)", inspect.cleandoc(doc), re.M):  # Sphinx fields
        out.setdefault(m.group(1), m.group(2))
    for para in inspect.cleandoc(doc).split("\n\n"):
        starts = list(_KEYS_START.finditer(para))
        for m, nxt in zip(starts, [*starts[1:], None], strict=False):  # each start and the next one
            text = para[m.end() : nxt.start() if nxt is not None else len(para)].strip().rstrip(";").strip()
            for name in re.findall(r"``(\w+)``", m.group("names")):
                out.setdefault(name, text)
    return out


def _prose(doc: str) -> str:
    """A docstring as one Markdown table cell."""
    text = " ".join(inspect.cleandoc(doc).split())
    text = re.sub(r":\w+:`~?([^`]+)`", r"`\1`", text)  # :mod:`x` -> `x`
    return text.replace("``", "`").replace("|", "\\|")


def _value(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_value(x)}" for k, x in v.items()) + "}" if v else "{}"
    if isinstance(v, str):
        return f'"{v}"' if v == "" else v
    return str(v)


def _bounds(metadata: list[Any]) -> list[str]:
    out = []
    for m in metadata:
        for cls, op, attr in (
            (annotated_types.Gt, ">", "gt"),
            (annotated_types.Ge, "≥", "ge"),
            (annotated_types.Lt, "<", "lt"),
            (annotated_types.Le, "≤", "le"),
        ):
            if isinstance(m, cls):
                out.append(f"{op} {_value(getattr(m, attr))}")
        if isinstance(m, annotated_types.MinLen):
            out.append(f"at least {m.min_length}")
        pattern = getattr(m, "pattern", None)
        if isinstance(pattern, str):
            out.append(f"matching `{pattern}`")
        if isinstance(m, FieldInfo):
            out += _bounds(list(m.metadata))
    return out


def _is_union(tp: Any) -> bool:
    return typing.get_origin(tp) in (Union, types.UnionType)


def _type(tp: Any, metadata: list[Any] | None = None) -> str:
    """A field's type in words, with its bounds."""
    bounds = _bounds(metadata or [])
    if typing.get_origin(tp) is Annotated:
        base, *extra = typing.get_args(tp)
        return _type(base, [*(metadata or []), *extra])
    if _is_union(tp):
        args = typing.get_args(tp)
        words = list(dict.fromkeys(_type(a) for a in args if a is not type(None)))  # a union of sections: once
        text = " or ".join(words) + (" or null" if type(None) in args else "")
        return text + (f" ({', '.join(bounds)})" if bounds else "")
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        text = "one of " + ", ".join(f"`{_value(a)}`" for a in args) if len(args) > 1 else f"`{_value(args[0])}`"
    elif origin is tuple:
        text = "[" + ", ".join(_type(a) for a in args) + "]"
    elif origin is list:
        text = f"list of {_type(args[0])}"
    elif origin is dict:
        text = f"mapping {_type(args[0])} → {_type(args[1])}"
    elif isinstance(tp, type) and issubclass(tp, BaseModel):
        text = "mapping"
    elif tp is bool:
        text = "true/false"
    elif tp is int:
        text = "integer"
    elif tp is float:
        text = "number"
    elif tp is str:
        text = "string"
    elif tp is Any:
        text = "any"
    else:
        text = getattr(tp, "__name__", str(tp))
    return text + (f" ({', '.join(bounds)})" if bounds else "")


def _models_in(tp: Any) -> list[type[BaseModel]]:
    """The models a field's type holds (a section, a list of them, a mapping to them, a union of them)."""
    if typing.get_origin(tp) is Annotated:
        return _models_in(typing.get_args(tp)[0])
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    out: list[type[BaseModel]] = []
    for a in typing.get_args(tp):
        out += _models_in(a)
    return out


def _sub_path(path: str, tp: Any) -> str:
    """Where the models of a field of type ``tp`` at ``path`` sit: ``path``, ``path[]`` or ``path.<key>``."""
    if typing.get_origin(tp) is Annotated:
        return _sub_path(path, typing.get_args(tp)[0])
    origin = typing.get_origin(tp)
    if origin is list:
        return _sub_path(f"{path}[]", typing.get_args(tp)[0])
    if origin is dict:
        key, value = typing.get_args(tp)
        return _sub_path(f"{path}.<{'n' if key is int else 'name'}>", value)
    return path


def _variant(model: type[BaseModel]) -> str:
    """A discriminated variant's tag, e.g. ``kind: uav`` or ``type: circle``."""
    for name in ("kind", "type"):
        f = model.model_fields.get(name)
        if f is not None and typing.get_origin(f.annotation) is Literal:
            return f"{name}: {typing.get_args(f.annotation)[0]}"
    return model.__name__


def _first_sentence(doc: str) -> str:
    text = " ".join(inspect.cleandoc(doc).split("\n\n")[0].split())
    end = text.find(". ")
    return text if end < 0 else text[: end + 1]


@dataclasses.dataclass
class Section:
    path: str
    title: str
    doc: str
    rows: list[Row]


def _model_default(info: FieldInfo) -> str:
    if info.default_factory is not None:
        return _value(info.default_factory())  # type: ignore[call-arg]
    if info.default is PydanticUndefined:
        return "**required**"
    if isinstance(info.default, BaseModel):
        return "(section)"
    return _value(info.default)


def model_sections(
    model: type[BaseModel], path: str, title: str, settings: dict[str, type], tag: str = ""
) -> Iterator[Section]:
    """``model``'s keys as a section at ``path``, then every section inside it, depth first; ``tag``: the
    variant the section belongs to (``kind: uav``), named in the titles of the sections inside it."""
    docs = attribute_docs(model)
    rows: list[Row] = []
    nested: list[Iterator[Section]] = []
    for name, info in model.model_fields.items():
        key = f"{path}.{name}" if path else name
        models = _models_in(info.annotation)
        kind = _type(info.annotation, list(info.metadata))
        if key in settings:
            kind = f"mapping (its keys: section `{key}`)"
            nested.append(settings_sections_of(settings[key], key))
        elif models:
            sub = _sub_path(key, info.annotation)
            where = ", ".join(f"`{sub}` ({_variant(m)})" for m in models) if len(models) > 1 else f"`{sub}`"
            kind = f"{kind} (section {where})"
            for m in models:
                inner = _variant(m) if len(models) > 1 else tag
                nested.append(model_sections(m, sub, f"{sub} ({inner})" if inner else sub, settings, inner))
        meaning = docs.get(name) or (_first_sentence(models[0].__doc__ or "") if len(models) == 1 else "")
        rows.append((key, kind, _model_default(info), _prose(meaning)))
    yield Section(path, title, _prose(model.__doc__ or ""), rows)
    for it in nested:
        yield from it


def settings_sections_of(cls: type, path: str, base: Any = None) -> Iterator[Section]:
    """A settings dataclass's keys as a section at ``path`` (nested dataclasses as sections of their own);
    ``base``: the instance whose values are the defaults (a nested one: its parent's default's)."""
    if base is None:
        base = cls()
    docs = attribute_docs(cls)
    hints = typing.get_type_hints(cls, include_extras=True)
    rows: list[Row] = []
    nested: list[Iterator[Section]] = []
    for f in dataclasses.fields(cls):
        key = f"{path}.{f.name}"
        default = getattr(base, f.name)
        if dataclasses.is_dataclass(default) and not isinstance(default, type):
            rows.append((key, f"mapping (section `{key}`)", "(section)", _prose(docs.get(f.name, ""))))
            nested.append(settings_sections_of(type(default), key, default))
            continue
        shown = _value(default)
        shown, meaning = _SET_BY_THE_LOADER.get(key, (shown, docs.get(f.name, "")))
        rows.append((key, _type(hints.get(f.name, Any)), shown, _prose(meaning)))
    doc = _prose((cls.__doc__ or "").split("\n\n")[0])
    yield Section(path, path, f"{doc} (`{cls.__module__}.{cls.__qualname__}`)", rows)
    for it in nested:
        yield from it


_SET_BY_THE_LOADER = {
    "controller.mpc.dt_s": (
        "1 / `controller.rate_hz`",
        "the model step [s]: the control period; if given, it must equal 1 / ``controller.rate_hz``.",
    ),
    "ftcc.supervisor.leader": (
        "`formation.leader`",
        "the vehicle whose own FDD reports the supervisor watches as the leader's: a severe fault on its"
        " motors aborts the mission, a degraded one slows it.",
    ),
}
"""Settings keys whose default the loader sets from other keys: (default shown, meaning)."""


HEADER = """\
# Experiment config: every key

Generated from the loader's own models by `python -m tools.config_reference --write`
(`tests/unit/test_config_reference.py` fails when this file is not what it prints); how to write an
experiment, with an example: README, "Writing an experiment".

- A file is validated in full before anything starts: an unknown key, a wrong type, a value out of the
  bounds below, inconsistent rates and dangling references are refused with their path
  (`ground-station validate FILE`: exit 0, or 2 with every problem).
- Types are strict: a number is a number (`true` or `"1"` is refused), an integer has no fraction, a
  flag is `true` or `false`; a pair (`[x, y]`) is a YAML list. A key given twice is refused.
- A driver URL (`vehicles[].transport`, `mocap.source`) is checked by its driver: its options
  (`docs/transports.md`, `docs/natnet.md`), and any parameter it does not read (misspelt).
- Vehicles are layered before validation: `defaults.<kind>` (`uav`, `ugv`) → `vehicle_types.<type>`
  (named by a vehicle's `type`) → the vehicle's own keys, deep-merged. Both layers take any key of
  `vehicles[]` below.
- `--set dotted.path=value` on `run` and `validate` overrides any key below (list items by index,
  `vehicles[2].limits.wheel_speed_radps=8`, or vehicles by name, `vehicles.f1.rigid_body_id=4`).
- *required*: the key has no default. A number's bounds are in its type; "or null" means the key
  may be `null` (its meaning says what that does).
"""


def render() -> str:
    out = [HEADER]
    sections = list(model_sections(ExperimentConfig, "", "top level", settings_sections()))
    # the same keys in every variant (a UAV's and a UGV's initial_pose): once, without the variant
    times = Counter((s.path, tuple(s.rows)) for s in sections)
    seen: set[tuple[str, tuple[Row, ...]]] = set()
    for s in sections:
        key = (s.path, tuple(s.rows))
        if key in seen:
            continue
        seen.add(key)
        title = s.path if times[key] > 1 else s.title
        out.append(f"\n## `{title}`\n" if s.path else "\n## Top level\n")
        if s.doc:
            out.append(f"\n{s.doc}\n")
        out.append("\n| key | type | default | meaning |\n|---|---|---|---|\n")
        out += [f"| `{k}` | {t} | {d} | {m} |\n" for k, t, d, m in s.rows]
    return "".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.config_reference", description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"write {DOC.relative_to(DOC.parents[1])}")
    args = ap.parse_args(argv)
    text = render()
    if args.write:
        DOC.write_text(text, encoding="utf-8")
        print(f"wrote {DOC}")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
