"""Scenarios in and out of YAML: Drake's ``yaml_load_typed`` with the checks it lacks (duplicate
keys and malformed YAML named by line, a bound on the document's size and on alias expansion,
old spellings named, every field's type checked before Drake's loader reads it), and
``yaml_dump_typed`` to write one."""

from __future__ import annotations

import dataclasses as dc
import os
from pathlib import Path

from vtc_drake.config.schema import (
    OLD_KINDS,
    Mesh,
    Scenario,
    coupling_kind,
)
from vtc_drake.errors import ConfigError

__all__ = ["MAX_SCENARIO_BYTES", "MAX_YAML_NODES", "load_scenario", "parse_scenario",
           "save_scenario", "yaml_tree"]


def yaml_tree(text: str, where: str):
    """The YAML document as plain data (tagged mappings get a ``"!"`` entry with the tag),
    for the checks ``yaml_load_typed`` does not make: malformed YAML and duplicate keys
    (both errors naming the line), and the spellings of earlier versions."""
    import yaml

    base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's parser when installed

    class Loader(base):
        pass

    def mapping(loader, node):
        loader.flatten_mapping(node)
        out = {}
        for kn, vn in node.value:
            k = loader.construct_object(kn, deep=True)
            if k in out:
                raise ConfigError(f"{where}: line {kn.start_mark.line + 1}: key {k!r} appears "
                                  "twice")
            out[k] = loader.construct_object(vn, deep=True)
        return out

    def tagged(loader, suffix, node):
        if isinstance(node, yaml.MappingNode):
            d = mapping(loader, node)
            d["!"] = suffix
            return d
        if isinstance(node, yaml.SequenceNode):
            return loader.construct_sequence(node, deep=True)
        return loader.construct_scalar(node)

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    Loader.add_multi_constructor("!", tagged)
    try:
        _check_expansion(yaml.compose(text, Loader=base), where)
        return yaml.load(text, Loader=Loader)
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}: not valid YAML: {' '.join(str(e).split())}") from None


#: the most values a scenario's YAML may expand to (aliases repeat what they name)
MAX_YAML_NODES = 1_000_000


def _check_expansion(root, where: str) -> None:
    """Refuse a document whose aliases expand it past :data:`MAX_YAML_NODES` values (a
    "billion laughs" file is a few kB that expands to gigabytes)."""
    import yaml

    size: dict[int, int] = {}

    def count(node) -> int:
        k = id(node)
        if k in size:
            return size[k]
        size[k] = 1  # a cycle counts once
        if isinstance(node, yaml.SequenceNode):
            total = 1 + sum(count(c) for c in node.value)
        elif isinstance(node, yaml.MappingNode):
            total = 1 + sum(count(a) + count(b) for a, b in node.value)
        else:
            total = 1
        size[k] = total
        return total

    if root is not None and count(root) > MAX_YAML_NODES:
        raise ConfigError(f"{where}: its aliases expand to {count(root):.3g} values (more than "
                          f"{MAX_YAML_NODES}): not a scenario")


def _check_spellings(tree, where: str) -> None:
    """Name the current spelling for what earlier versions wrote."""
    if not isinstance(tree, dict):
        raise ConfigError(f"{where}: a scenario is a mapping of fields, got {type(tree).__name__}")
    if "integrator" in tree:
        raise ConfigError(
            f"{where}: 'integrator:' is now 'simulator:', Drake's SimulatorConfig "
            "(integration_scheme, max_step_size, accuracy, use_error_control)")
    h = tree.get("human")
    if isinstance(h, dict) and "!" not in h and "kind" in h:
        tag = {"impedance": "ImpedanceHand", "force": "ForceProfile"}.get(h["kind"],
                                                                           "ImpedanceHand")
        raise ConfigError(f"{where}: human.kind={h['kind']!r}: humans are tagged now: write "
                          f"'human: !{tag} {{...}}' without 'kind'")
    c = tree.get("coupling")
    if isinstance(c, dict) and "!" not in c and "kind" in c:
        kind = c["kind"]
        if kind in OLD_KINDS:
            coupling_kind(kind)
        tag = {"vc": "VirtualCoupling", "transparent": "TransparentCoupling",
               "custom": "CustomCoupling"}.get(kind, "VirtualCoupling")
        raise ConfigError(f"{where}: coupling.kind={kind!r}: couplings are tagged now: write "
                          f"'coupling: !{tag} {{...}}' without 'kind'")


def check_types(node, tp, path: str, errors: list) -> None:
    """Each value of the YAML tree against the dataclass field's type, named by its path
    (``yaml_load_typed``'s own messages name neither the field nor the file's line)."""
    import typing

    def bad(what):
        errors.append(f"{path}={node!r} must be {what}")

    origin, args = typing.get_origin(tp), typing.get_args(tp)
    number = isinstance(node, (int, float)) and not isinstance(node, bool)
    if isinstance(node, str):  # YAML 1.1 reads 1e-9 (no dot) as a string; Drake takes it
        try:
            float(node)
            number = True
        except ValueError:
            pass
    if tp is float:
        if not number:
            bad("a number")
    elif tp is int:
        if not (isinstance(node, int) and not isinstance(node, bool)):
            bad("a whole number")
    elif tp is bool:
        if not isinstance(node, bool):
            bad("true or false")
    elif tp is str:
        if not isinstance(node, str):
            bad("a string")
    elif origin is list:
        if not isinstance(node, list):
            bad("a list" + (" (one entry per joint)" if args and args[0] is float else ""))
            return
        for i, item in enumerate(node):
            if args and args[0] is float and isinstance(item, list) and path.split(".")[-1] in (
                    "B_vc", "K_vc", "b_v"):
                errors.append(f"{path}: a full matrix is written '!GainMatrix {{rows: "
                              f"{node}}}' (a plain list is the per-joint diagonal)")
                return
            check_types(item, args[0] if args else typing.Any, f"{path}[{i}]", errors)
    elif origin is typing.Union:
        if node is None and type(None) in args:
            return
        classes = [a for a in args if dc.is_dataclass(a)]
        lists = [a for a in args if typing.get_origin(a) is list]
        if isinstance(node, list) and lists:
            check_types(node, lists[0], path, errors)
        elif isinstance(node, dict) and "!" in node:
            named = [c for c in classes if c.__name__ == node["!"]]
            if named:
                check_types(node, named[0], path, errors)
            elif classes:
                errors.append(f"{path}: !{node['!']} is not one of "
                              f"{', '.join('!' + c.__name__ for c in classes)}")
        elif len(classes) == 1:
            check_types(node, classes[0], path, errors)
    elif dc.is_dataclass(tp):
        if not isinstance(node, dict):
            bad("a mapping of fields")
            return
        hints = typing.get_type_hints(tp)
        for k, v in node.items():
            if k != "!" and k in hints:
                check_types(v, hints[k], f"{path}.{k}" if path else str(k), errors)


def parse_scenario(text: str, where: str, defaults=None) -> Scenario:
    from pydrake.common.yaml import yaml_load_typed

    tree = yaml_tree(text, where)
    _check_spellings(tree, where)
    errors: list[str] = []
    check_types(tree, Scenario, "", errors)
    if errors:
        raise ConfigError("\n".join(f"{where}: {e}" for e in errors))
    try:
        if defaults is None:
            return yaml_load_typed(schema=Scenario, data=text)
        return yaml_load_typed(schema=Scenario, data=text, defaults=defaults)
    except ConfigError:
        raise
    except (RuntimeError, ValueError, TypeError, AssertionError) as e:  # Drake: unknown keys,
        # type errors (a mapping where a list is due fails an assertion of its loader)
        raise ConfigError(f"{where}: {' '.join(str(e).split())}") from None


#: the largest scenario file read: a scenario is a page of YAML; 512 kB hold a hand trajectory
#: of about 20 000 waypoints, which Drake's YAML reader (pure Python) takes ~10 s to read
MAX_SCENARIO_BYTES = 512 * 1024


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Load a :class:`Scenario` from a YAML file (unknown keys are an error).

    Missing keys take the dataclass defaults (the paper's parameters). Variants are tagged
    (``coupling: !TransparentCoupling {...}``). A relative ``model_file`` resolves against the
    YAML file's folder.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise ConfigError(f"scenario file {path!r} must be a path")
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"scenario file {str(path)!r} is a folder, not a YAML file")
    if not p.exists():
        raise ConfigError(f"scenario file {str(path)!r}: no such file")
    if not p.is_file():
        raise ConfigError(f"scenario file {str(path)!r} is not a regular file (a device or a "
                          "pipe)")
    if p.stat().st_size > MAX_SCENARIO_BYTES:
        raise ConfigError(f"scenario file {str(path)!r} is {p.stat().st_size / 1024:.0f} kB; "
                          f"a scenario is at most {MAX_SCENARIO_BYTES // 1024} kB of YAML")
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"scenario file {str(path)!r}: {e}") from None
    s = parse_scenario(text, str(p))
    for o in s.objects:
        if isinstance(o, Mesh) and o.file and not Path(o.file).is_absolute():
            cand = p.parent / o.file
            if cand.exists():
                o.file = str(cand)
    for arm in (s.device.arm, s.proxy.arm, s.device.estimate_arm):
        if arm is not None and arm.model_file and not Path(arm.model_file).is_absolute():
            cand = p.parent / arm.model_file
            if cand.exists():
                arm.model_file = str(cand)
    return s


def save_scenario(s: Scenario, path: str | os.PathLike) -> Path:
    """Write a scenario as YAML (atomically)."""
    from pydrake.common.yaml import yaml_dump_typed

    from vtc_drake.files import atomic_write_text

    return atomic_write_text(Path(path), yaml_dump_typed(s))
