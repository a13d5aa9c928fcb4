"""Plugin registry: kinds, register / create / available, entry-point discovery.

Every part of the servo loop is a plugin of one *kind* (``backend``, ``centerline``,
``features``, ``estimator``, ``controller``, ``planner``, ``task``) registered under a
*name*.

Built-in plugins are declared as entry points in ``pyproject.toml`` (group
``rodexp.<kind>``), exactly as a third-party package declares its own, so listing what is
registered imports no implementation. ``register`` adds a plugin at run time (tests,
notebooks).

Each plugin class carries a ``Config`` dataclass (its parameter schema). ``create`` checks
the parameters against it, so a mistyped key fails with the key's name and the allowed
ones, and a wrong type fails with the key and the expected type.

    >>> from rodexp import registry
    >>> registry.available("estimator")          # doctest: +SKIP
    ['bfgs', 'dfp', 'r1', ...]
    >>> est = registry.create("estimator", "r1")  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

KINDS: tuple[str, ...] = (
    "backend", "centerline", "features", "estimator", "controller", "planner", "task",
)
ENTRY_POINT_PREFIX = "rodexp."


class RegistryError(LookupError):
    """An unknown kind or plugin name, or a plugin that cannot be loaded."""


class PluginConfigError(ValueError):
    """Parameters that do not fit a plugin's config schema."""


@dataclass(frozen=True)
class PluginSpec:
    """Plain data about one plugin: listing specs imports nothing.

    ``target`` is either ``"module:attr"`` or the plugin class itself.
    ``source`` says where the spec came from (``entry-point:<dist>`` or ``runtime``).
    """

    kind: str
    name: str
    target: Any
    source: str = "runtime"

    def load(self) -> type:
        if not isinstance(self.target, str):
            return self.target
        module_name, _, attr = self.target.partition(":")
        try:
            obj: Any = importlib.import_module(module_name)
            for part in attr.split("."):
                obj = getattr(obj, part)
        except Exception as exc:  # noqa: BLE001 - re-raised with context
            raise RegistryError(
                f"{self.kind} plugin {self.name!r} ({self.source}) could not be loaded from "
                f"{self.target!r}: {type(exc).__name__}: {exc}"
            ) from exc
        return obj


_runtime: dict[str, dict[str, PluginSpec]] = {k: {} for k in KINDS}
_entry_point_cache: dict[str, dict[str, PluginSpec]] | None = None


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        hint = difflib.get_close_matches(kind, KINDS, n=1)
        msg = f"unknown plugin kind {kind!r}; kinds are: {', '.join(KINDS)}"
        if hint:
            msg += f". Did you mean {hint[0]!r}?"
        raise RegistryError(msg)


def _discover() -> dict[str, dict[str, PluginSpec]]:
    global _entry_point_cache
    if _entry_point_cache is None:
        found: dict[str, dict[str, PluginSpec]] = {k: {} for k in KINDS}
        installed = entry_points()  # one pass over the distributions (not one per kind)
        for kind in KINDS:
            for ep in installed.select(group=ENTRY_POINT_PREFIX + kind):
                dist = getattr(ep, "dist", None)
                dist_name = getattr(dist, "name", "?") if dist is not None else "?"
                found[kind][ep.name] = PluginSpec(
                    kind, ep.name, ep.value, f"entry-point:{dist_name}"
                )
        _entry_point_cache = found
    return _entry_point_cache


def refresh() -> None:
    """Forget the cached entry points (after installing a plugin package at run time)."""
    global _entry_point_cache
    _entry_point_cache = None
    importlib.invalidate_caches()


def specs(kind: str) -> dict[str, PluginSpec]:
    """All specs of one kind, runtime registrations overriding entry points."""
    _check_kind(kind)
    merged = dict(_discover()[kind])
    merged.update(_runtime[kind])
    return merged


def available(kind: str) -> list[str]:
    """Sorted names registered for ``kind``."""
    return sorted(specs(kind))


def register(kind: str, name: str, target: Any = None, *, overwrite: bool = False) -> Callable:
    """Register ``target`` (a class or ``"module:attr"``) as plugin ``name`` of ``kind``.

    Usable as a decorator: ``@register("controller", "mine")``.
    """
    _check_kind(kind)
    if not name or not isinstance(name, str):
        raise RegistryError(f"plugin name must be a non-empty string, got {name!r}")

    def _do(obj: Any) -> Any:
        if name in _runtime[kind] and not overwrite:
            raise RegistryError(
                f"{kind} plugin {name!r} is already registered at run time; pass overwrite=True"
            )
        _runtime[kind][name] = PluginSpec(kind, name, obj, "runtime")
        return obj

    if target is None:
        return _do
    _do(target)
    return target


def unregister(kind: str, name: str) -> None:
    """Remove a run-time registration (entry points are not affected)."""
    _check_kind(kind)
    _runtime[kind].pop(name, None)


def get_spec(kind: str, name: str) -> PluginSpec:
    all_specs = specs(kind)
    if name not in all_specs:
        names = sorted(all_specs)
        listed = ", ".join(names) or "(none)"
        msg = f"unknown {kind} plugin {name!r}; registered {kind} plugins: {listed}"
        hint = difflib.get_close_matches(str(name), names, n=1)
        if hint:
            msg += f". Did you mean {hint[0]!r}?"
        raise RegistryError(msg)
    return all_specs[name]


def get_class(kind: str, name: str) -> type:
    return get_spec(kind, name).load()


def config_schema(kind: str, name: str) -> type | None:
    """The plugin's ``Config`` dataclass, or None if it declares none."""
    cls = get_class(kind, name)
    schema = getattr(cls, "Config", None)
    if schema is not None and not dataclasses.is_dataclass(schema):
        raise RegistryError(f"{kind} plugin {name!r}: Config must be a dataclass")
    return schema


def validate_params(kind: str, name: str, params: dict[str, Any] | None = None) -> Any:
    """Check ``params`` against the plugin's schema and return a filled ``Config`` instance.

    Raises PluginConfigError naming the bad key and what is allowed.
    """
    schema = config_schema(kind, name)
    params = dict(params or {})
    if schema is None:
        if params:
            raise PluginConfigError(
                f"{kind} plugin {name!r} takes no parameters, got: {', '.join(sorted(params))}"
            )
        return None
    return build_config(schema, params, where=f"{kind} plugin {name!r}")


def build_config(schema: type, params: dict[str, Any], where: str) -> Any:
    """Merge ``params`` into the dataclass ``schema`` with OmegaConf's type checking."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    allowed = [f.name for f in dataclasses.fields(schema)]
    unknown = [k for k in params if k not in allowed]
    if unknown:
        parts = []
        for key in unknown:
            hint = difflib.get_close_matches(key, allowed, n=1)
            parts.append(f"{key!r}" + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        raise PluginConfigError(
            f"{where}: unknown parameter {', '.join(parts)}; allowed: {', '.join(allowed)}"
        )
    params = _integral_floats_to_int(schema, _plain(params))
    try:
        base = OmegaConf.structured(schema)
        merged = OmegaConf.merge(base, OmegaConf.create(params))
        obj = OmegaConf.to_object(merged)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None) or getattr(exc, "key", None)
        if not key:  # e.g. a scalar given for a nested group: find the key that fails
            for k, v in params.items():
                try:
                    OmegaConf.merge(OmegaConf.structured(schema), OmegaConf.create({k: _plain(v)}))
                except OmegaConfBaseException:
                    key = k
                    break
        field_types = {f.name: f.type for f in dataclasses.fields(schema)}
        expected = field_types.get(str(key).split(".")[0], "?") if key else "?"
        raise PluginConfigError(
            f"{where}: bad value for parameter {key!r} (expected {expected}): "
            f"{str(exc).splitlines()[0]}"
        ) from None
    post = getattr(obj, "validate", None)
    if callable(post):
        try:
            post()
        except ValueError as exc:
            raise PluginConfigError(f"{where}: {exc}") from None
    return obj


def _integral_floats_to_int(schema: type, params: dict[str, Any]) -> dict[str, Any]:
    """``max_steps=1e7`` means 10,000,000: a float with an integral value given for an ``int``
    field (also in nested dataclasses) becomes that int; ``1.5`` still fails with the key."""
    import typing

    try:
        hints = typing.get_type_hints(schema)
    except Exception:  # noqa: BLE001 - unresolvable annotations: leave the values alone
        return params
    out = dict(params)
    for key, value in params.items():
        hint = hints.get(key)
        if hint is None:
            continue
        args = typing.get_args(hint)
        is_int = hint is int or (type(None) in args and int in args and len(args) == 2)
        if is_int and isinstance(value, float) and math.isfinite(value) and value.is_integer():
            out[key] = int(value)
        elif dataclasses.is_dataclass(hint) and isinstance(value, dict):
            out[key] = _integral_floats_to_int(hint, value)
    return out


def _plain(value: Any) -> Any:
    """Turn OmegaConf containers / tuples into plain dicts and lists for merging."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(value, (DictConfig, ListConfig)):
            return OmegaConf.to_container(value, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist") and hasattr(value, "dtype"):
        return value.tolist()
    return value


def create(kind: str, name: str, **params: Any) -> Any:
    """Instantiate plugin ``name`` of ``kind`` with validated ``params``.

    A plugin class with a ``Config`` schema is constructed as ``cls(cfg)`` where ``cfg`` is
    the filled ``Config`` instance; one without a schema as ``cls()``.
    """
    cls = get_class(kind, name)
    cfg = validate_params(kind, name, params)
    obj = cls(cfg) if cfg is not None else cls()
    try:
        obj.plugin_name = name
    except AttributeError:  # pragma: no cover - slots
        pass
    return obj


def create_from_config(kind: str, node: Any, **extra: Any) -> Any:
    """Instantiate from a config group node ``{name: ..., <params>}`` (Hydra's layout)."""
    params = _plain(node)
    if not isinstance(params, dict) or "name" not in params:
        raise PluginConfigError(f"config group {kind!r} must be a mapping with a 'name' key")
    name = params.pop("name")
    params.update(extra)
    return create(kind, name, **params)


def describe() -> str:
    """Human-readable listing of every registered plugin, by kind."""
    lines = []
    for kind in KINDS:
        s = specs(kind)
        lines.append(f"{kind}:")
        for name in sorted(s):
            lines.append(f"  {name:<20} {s[name].source}")
    return "\n".join(lines)
