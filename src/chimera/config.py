"""Typed configuration: pydantic sections that reject unknown keys, loaded from and dumped to YAML.

Every stage defines its own section model deriving from :class:`Section`; a run saves the
resolved configuration so that it can be reproduced.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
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


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate keys (PyYAML lets the last one win silently)
    and aliases (an alias bomb expands exponentially once validated)."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.MarkedYAMLError(
                None, None, "aliases (*name) are not accepted", event.start_mark
            )
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.setdefault(key, key_node.start_mark.line + 1)
            except TypeError:
                raise yaml.MarkedYAMLError(
                    None, None, "a mapping key must be a plain value", key_node.start_mark
                ) from None
            if first != key_node.start_mark.line + 1:
                raise yaml.MarkedYAMLError(
                    None,
                    None,
                    f"duplicate key {str(key)[:40]!r} (first on line {first})",
                    key_node.start_mark,
                )
        return super().construct_mapping(node, deep)


def parse_yaml(text: str, path: str | Path, error: type[Exception] = ConfigError) -> Any:
    """Parse untrusted YAML text; any problem is one ``error`` line naming ``path`` and line.

    OpenCV's ``%YAML:1.0`` directive (not YAML 1.1) is commented out so line numbers hold.
    """
    from chimera.errors import DataError

    def fail(message: str, line: int | None) -> Exception:
        if error is DataError:
            return DataError(message, path, line)
        where = f"{path}:{line}" if line is not None else str(path)
        return error(f"{where}: {message}")

    if text.lstrip().startswith("%YAML:"):
        first, _, rest = text.partition("\n")
        text = "#" + first + "\n" + rest
    loader = None
    try:
        loader = _StrictLoader(text)  # its reader already rejects non-printable characters
        return loader.get_single_data()
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        problem = " ".join(str(e.problem or e.context or "invalid YAML").split())
        line = None if mark is None else mark.line + 1
        raise fail(f"not valid YAML: {problem[:200]}", line) from None
    except yaml.YAMLError as e:
        raise fail(f"not valid YAML: {' '.join(str(e).split())[:200]}", None) from None
    except RecursionError:
        raise fail("not valid YAML: nested too deeply", None) from None
    finally:
        if loader is not None:
            loader.dispose()


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping (OpenCV's ``%YAML:1.0`` header accepted); errors name the file."""
    from chimera.errors import DataError
    from chimera.io.safe_open import read_text

    path = Path(path)
    try:
        text = read_text(path)
    except DataError as e:
        raise ConfigError(str(e)) from None
    data = parse_yaml(text, path, ConfigError)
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
