"""The override language of ``--set PATH=VALUE``: a field by its path (``walls[0].position``),
or a variant switched by a tagged value (``coupling=!TransparentCoupling {eta: 0.8}``), each
type-checked as a file's field would be."""

from __future__ import annotations

import copy
import dataclasses as dc

from vtc_drake.config.checks import GainMatrix, as_gain
from vtc_drake.config.schema import COUPLING_KINDS, CouplingGains, Scenario, make_coupling
from vtc_drake.config.yaml_io import check_types, parse_scenario, yaml_tree
from vtc_drake.errors import ConfigError

__all__ = ["apply_overrides", "path_step", "path_tokens", "yaml_value"]


def apply_overrides(s: Scenario, items) -> Scenario:
    """A copy of ``s`` with ``PATH=VALUE`` overrides applied, e.g. ``coupling.eta=0.8``,
    ``walls[0].position=0.7``, ``human.stiffness=[0.2, 0.1]``; a tagged value switches a
    variant: ``coupling=!TransparentCoupling {eta: 0.8}`` (its other fields keep the current
    values where the variants share them). VALUE is YAML. Errors name the override."""
    if isinstance(items, str):  # one override
        items = [items]
    if not isinstance(s, Scenario):
        raise ConfigError(f"apply_overrides: {s!r} is not a Scenario")
    items = list(items)
    try:  # the types checked once for consecutive plain overrides (a sweep's case has several)
        return _apply_overrides(s, items, one_by_one=False)
    except _RecheckOneByOne:
        return _apply_overrides(s, items, one_by_one=True)


def _apply_overrides(s: Scenario, items: list, *, one_by_one: bool) -> Scenario:
    import yaml

    s = copy.deepcopy(s)
    pending = []  # plain overrides assigned since the last type check
    for item in items:
        path, eq, text = item.partition("=")
        path, text = path.strip(), text.strip()
        if not eq or not path:
            raise ConfigError(f"--set {item!r} must be PATH=VALUE (e.g. coupling.eta=0.8)")
        if text.startswith("!"):
            s = _type_checked(s, pending)
            keys = path.split(".")
            if any("[" in k for k in keys):
                raise ConfigError(f"--set {item!r}: a tagged value needs a path of field names")
            if keys == ["coupling"]:  # keep the gains across a switch of variant
                tree = yaml_tree(text, f"--set {item!r}")
                if isinstance(tree, dict) and tree.get("!") in {
                        c.__name__ for c in COUPLING_KINDS.values()}:
                    cls = next(c for c in COUPLING_KINDS.values() if c.__name__ == tree["!"])
                    gains = {k: getattr(s.coupling, k) for k in ("B_vc", "K_vc", "b_v")}
                    s.coupling = make_coupling(cls.kind, **gains)
            doc = "".join(f"{'  ' * d}{k}:\n" for d, k in enumerate(keys[:-1]))
            doc += f"{'  ' * (len(keys) - 1)}{keys[-1]}: {text}\n"
            s = parse_scenario(doc, f"--set {item!r}", defaults=s)
            continue
        try:
            value = yaml_value(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"--set {item!r}: not valid YAML: {' '.join(str(e).split())}") \
                from None
        obj, tokens = s, path_tokens(path, item)
        for tok in tokens[:-1]:
            obj = path_step(obj, tok, item)
        _assign(obj, tokens[-1], value, item)
        pending.append((item, path, value))
        if one_by_one:
            s = _type_checked(s, pending)
    return _type_checked(s, pending)


def _type_checked(s: Scenario, pending: list) -> Scenario:
    """``s`` re-read through YAML, the types checked as a file's would be, for the plain
    overrides ``pending`` (``(item, path, value)``, cleared) assigned since the last check."""
    from pydrake.common.yaml import yaml_dump_typed

    if not pending:
        return s
    todo = list(pending)
    pending.clear()
    try:
        return parse_scenario(yaml_dump_typed(s), f"--set {todo[-1][0]!r}")
    except (ValueError, TypeError, RuntimeError, AttributeError) as e:
        if len(todo) > 1:
            raise _RecheckOneByOne() from None
        item, path, value = todo[0]
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(f"--set {item!r}: {value!r} has the wrong type for {path} "
                          f"({' '.join(str(e).split())[:120]})") from None


class _RecheckOneByOne(Exception):
    """Several overrides checked at once failed: check them one at a time to name the one."""


def yaml_value(text: str):
    """A YAML value, with numbers as YAML 1.2 reads them (PyYAML takes ``1e-5`` for a
    string)."""
    import yaml

    value = yaml.safe_load(text) if text else ""

    def num(v):
        if isinstance(v, str):
            try:
                return float(v) if any(c in v for c in ".eEn") else int(v)
            except ValueError:
                return v
        if isinstance(v, list):
            return [num(x) for x in v]
        return v

    return num(value)


def path_tokens(path: str, item: str) -> list:
    import re

    tokens = []
    for part in path.split("."):
        m = re.fullmatch(r"([A-Za-z_]\w*)((?:\[\d+\])*)", part)
        if not m:
            raise ConfigError(f"--set {item!r}: {part!r} is not a field name (or name[index])")
        tokens.append(m.group(1))
        tokens += [int(x) for x in re.findall(r"\[(\d+)\]", m.group(2))]
    return tokens


def _field_names(obj) -> list[str] | None:
    if dc.is_dataclass(obj):
        return [f.name for f in dc.fields(obj)]
    fields = getattr(type(obj), "__fields__", None)  # Drake's bound config structs
    return [f.name for f in fields] if fields is not None else None


def path_step(obj, tok, item):
    if isinstance(tok, int):
        if not isinstance(obj, list) or not 0 <= tok < len(obj):
            raise ConfigError(f"--set {item!r}: index [{tok}] is out of range")
        return obj[tok]
    names = _field_names(obj)
    if names is None:
        raise ConfigError(f"--set {item!r}: cannot look up {tok!r} in a {type(obj).__name__}")
    if tok not in names:
        raise ConfigError(f"--set {item!r}: {type(obj).__name__} has no field {tok!r} "
                          f"(fields: {', '.join(names)})")
    return getattr(obj, tok)


def _assign(obj, tok, value, item):
    if isinstance(tok, int):
        path_step(obj, tok, item)
        obj[tok] = value
        return
    path_step(obj, tok, item)
    if isinstance(obj, CouplingGains) and tok in ("B_vc", "K_vc", "b_v"):
        value = as_gain(value)  # a nested list is the matrix form
    if dc.is_dataclass(obj) and not isinstance(value, GainMatrix):
        import typing

        hint = typing.get_type_hints(type(obj)).get(tok)
        errors: list[str] = []
        if hint is not None:
            check_types(value, hint, tok, errors)
        if errors:
            raise ConfigError(f"--set {item!r}: {errors[0]}")
    try:
        setattr(obj, tok, value)
    except (TypeError, ValueError) as e:  # a Drake config struct checks the type itself
        want = "a number" if "float" in str(e) else "another type"
        raise ConfigError(f"--set {item!r}: {value!r} is not a valid "
                          f"{type(obj).__name__}.{tok} (it takes {want})") from None
