"""Typed configuration: pydantic sections that reject unknown keys, loaded from and dumped to YAML.

Every stage defines its own section model deriving from :class:`Section`; a run saves the
resolved configuration so that it can be reproduced.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml  # type: ignore[import-untyped]  # (types-PyYAML not in the venv)
from pydantic import BaseModel, ConfigDict, ValidationError

from chimera.errors import ConfigError

S = TypeVar("S", bound="Section")


class Section(BaseModel):
    """A configuration section: typos fail loudly with the key's name."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line per bad key, e.g. ``frontend.max_features: Input should be a valid integer``."""
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "<root>"
        msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
        lines.append(f"{source}: {key}: {msg}")
    return "\n".join(lines)


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping (OpenCV's ``%YAML:1.0`` header accepted); errors name the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    if text.startswith("%YAML:"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def load_section(model: type[S], path: str | Path | None) -> S:
    """Build ``model`` from a YAML file (or its defaults when ``path`` is None)."""
    if path is None:
        return model()
    try:
        return model.model_validate(load_yaml(path))
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, str(path))) from None


def dump_yaml(config: BaseModel, path: str | Path) -> None:
    """Write a resolved configuration atomically."""
    from chimera.io.atomic import atomic_write_text

    atomic_write_text(path, yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False))


def save_commented(config: BaseModel, path: str | Path) -> None:
    """Write ``config`` as commented YAML (atomically); it loads back to an equal config."""
    from chimera.io.atomic import atomic_write_text

    atomic_write_text(path, commented_yaml(config))


def commented_yaml(config: BaseModel) -> str:
    """YAML of ``config`` with every field's description as a comment above its key."""
    lines: list[str] = []
    _emit(config, config.model_dump(mode="json"), 0, lines)
    return "\n".join(lines) + "\n" if lines else "{}\n"


def _emit(model: BaseModel, data: dict[str, Any], depth: int, lines: list[str]) -> None:
    pad = "  " * depth
    for name, info in type(model).model_fields.items():
        lines += [f"{pad}# {c.strip()}" for c in (info.description or "").strip().splitlines()]
        value = getattr(model, name)
        if isinstance(value, BaseModel) and type(value).model_fields:
            lines.append(f"{pad}{name}:")
            _emit(value, data[name], depth + 1, lines)
        else:
            text = yaml.safe_dump(data[name], default_flow_style=True, width=1 << 30).strip()
            lines.append(f"{pad}{name}: {text.removesuffix('...').strip()}")
