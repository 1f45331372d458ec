"""The root configuration of a full run: one section per stage, assembled from a registry.

Each stage owns its section model (a :class:`chimera.config.Section`) in its own package; this
module only lists where they live. The stage modules are imported when the root model is first
built, not when this module is imported, so ``chimera --help`` stays fast and a stage that
imports GTSAM costs nothing until a configuration is actually needed. A stage whose config
module does not exist yet is left out (and reported by :func:`missing_sections`); any other
import failure propagates, so a broken section never disappears silently.
"""

from __future__ import annotations

import functools
import importlib
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, Field, create_model

from chimera.config import Section, load_section
from chimera.io.atomic import atomic_write_text

#: (YAML key, module, class) of every stage's section, in pipeline order. To add a stage, append
#: its entry here; ``chimera config dump`` and every run's saved ``config.yaml`` then include it.
SECTIONS: tuple[tuple[str, str, str], ...] = (
    ("vio", "chimera.vio.config", "VioConfig"),
    ("mesher", "chimera.mesher.mesher", "MesherConfig"),
    ("loop_closure", "chimera.lcd.detector", "LoopClosureConfig"),
    ("pgo", "chimera.pgo.online", "OnlinePgoConfig"),
    ("mapping", "chimera.semantics.config", "MappingConfig"),
    ("system", "chimera.pipeline.config", "SystemConfig"),
)


def _load_section_class(module: str, name: str) -> type[Section] | None:
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name == module or module.startswith(f"{e.name}."):
            return None  # the stage (or its config module) is not written yet
        raise
    cls = getattr(mod, name)
    if not (isinstance(cls, type) and issubclass(cls, Section)):
        raise TypeError(f"{module}.{name} is not a chimera.config.Section")
    return cls


@functools.cache
def pipeline_config_model() -> type[Section]:
    """The ``PipelineConfig`` model: a field per available section, defaulting to its defaults."""
    fields = {}
    for key, module, name in SECTIONS:
        cls = _load_section_class(module, name)
        if cls is not None:
            fields[key] = (cls, Field(default_factory=cls, description=cls.__doc__))
    return create_model("PipelineConfig", __base__=Section, **fields)  # type: ignore[call-overload]


def missing_sections() -> list[str]:
    """Registered sections whose module does not exist (yet)."""
    available = pipeline_config_model().model_fields
    return [f"{key} ({module}.{name})" for key, module, name in SECTIONS if key not in available]


def default_pipeline_config() -> Section:
    return pipeline_config_model()()


def load_pipeline_config(path: str | Path | None) -> Section:
    """The resolved configuration: defaults overridden by a YAML file; unknown keys fail by name."""
    return load_section(pipeline_config_model(), path)


def save_pipeline_config(config: Section, path: str | Path) -> None:
    """Write ``config`` as commented YAML (atomically); it loads back to an equal config."""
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
