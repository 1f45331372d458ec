"""SUITE.yaml: which command, on which datasets, over which grid of settings.

Everything is checked before the first job starts: a typo in a grid key would otherwise cost a
whole suite of runs, so a bad key or value fails the batch with one line naming SUITE.yaml.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from chimera.config import format_validation_error, load_yaml
from chimera.errors import ConfigError

Command = Literal["vio", "run", "map", "pgo"]
Metric = Literal["ate", "rpe", "map", "loops", "rtf"]
ALL_METRICS: tuple[Metric, ...] = ("ate", "rpe", "map", "loops", "rtf")

# which root-config sections each command reads (vio a root config: its VIO, the mesher of
# --mesh and how the stages run; map a MappingConfig; pgo no config file)
SECTIONS: dict[str, tuple[str, ...]] = {
    "vio": ("vio", "mesher", "system"),
    "run": ("vio", "mesher", "loop_closure", "pgo", "mapping", "system"),
    "map": ("mapping",),
    "pgo": (),
}
# config keys a command takes as a command-line option instead of a file
OPTION_KEYS: dict[str, dict[str, str]] = {"pgo": {"pgo.robust": "--robust"}}
# a `chimera run` keeps two threads busy; the others are single-threaded at heart
JOB_CPUS = {"vio": 1, "run": 2, "map": 1, "pgo": 1}


class SynthSpec(BaseModel):
    """A synthetic sequence generated once by ``chimera.datasets.generate``."""

    model_config = ConfigDict(extra="forbid")
    scene: str = "room"
    duration: float = Field(10.0, ge=0.1, le=3600.0)
    seed: int = Field(0, ge=0)
    scale: float = Field(1.0, ge=0.05, le=1.0)

    @property
    def name(self) -> str:
        return f"{self.scene}_{self.duration:g}s_seed{self.seed}_x{self.scale:g}"


class SynthEntry(BaseModel):
    model_config = ConfigDict(extra="forbid")
    synth: SynthSpec


class Suite(BaseModel):
    """The parsed suite file (see the README's "Batch evaluation")."""

    model_config = ConfigDict(extra="forbid")
    command: Command
    datasets: list[str | SynthEntry] = Field(min_length=1)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    repeat: int = Field(1, ge=1, le=1000)
    evaluate: list[Metric] = Field(default_factory=lambda: list(ALL_METRICS))
    args: list[str] = Field(
        default_factory=list, description="Fixed options for every job, e.g. ['--mesh']."
    )
    max_retries: int = Field(2, ge=0, le=10, description="Retries of a job whose worker died.")

    @field_validator("grid")
    @classmethod
    def _non_empty(cls, grid: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in grid.items():
            if not values:
                raise ValueError(f"grid key {key!r} has no values")
        return grid

    def settings(self) -> list[dict[str, Any]]:
        """The cartesian product of the grid, in file order (one empty setting without a grid)."""
        keys = list(self.grid)
        return [
            dict(zip(keys, combo, strict=True)) for combo in itertools.product(*self.grid.values())
        ]


def nested(overrides: dict[str, Any]) -> dict[str, Any]:
    """``{"vio.frontend.max_features": 200}`` → ``{"vio": {"frontend": {"max_features": 200}}}``."""
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"grid key {key!r} overlaps another grid key")
        node[leaf] = value
    return out


def load_suite(path: str | Path) -> Suite:
    """Parse and fully validate SUITE.yaml; every error is one line naming the file."""
    path = Path(path)
    try:
        suite = Suite.model_validate(load_yaml(path))
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, str(path))) from None
    _check_grid(suite, path)
    return suite


def _check_grid(suite: Suite, path: Path) -> None:
    from chimera.system.config import ChimeraConfig

    options = _command_options(suite.command)
    for opt in suite.args:
        if opt.startswith("--") and opt.split("=")[0] not in options:
            raise ConfigError(f"{path}: args: chimera {suite.command} has no option {opt}")
    allowed = SECTIONS[suite.command]
    for key in suite.grid:
        if key.startswith("--"):
            if key not in options:
                raise ConfigError(f"{path}: grid: chimera {suite.command} has no option {key}")
            continue
        if key in OPTION_KEYS.get(suite.command, {}):
            continue
        section = key.split(".")[0]
        if section not in allowed:
            reads = ", ".join(allowed) or "no config file (grid its options, e.g. --solver)"
            raise ConfigError(
                f"{path}: grid: {key}: chimera {suite.command} reads {reads}, not {section!r}"
            )
    for setting in suite.settings():
        config_keys = {k: v for k, v in setting.items() if not k.startswith("--")}
        try:
            ChimeraConfig.model_validate(nested(config_keys))
        except ValidationError as e:
            raise ConfigError(format_validation_error(e, f"{path}: grid")) from None


def _command_options(command: str) -> set[str]:
    """Every ``--option`` of ``chimera COMMAND`` (read from the CLI itself, so never stale)."""
    import typer

    from chimera.cli import app

    cmd = getattr(typer.main.get_command(app), "commands", {})[command]
    return {o for p in cmd.params for o in (*p.opts, *p.secondary_opts) if o.startswith("--")}


def resolve_datasets(
    suite: Suite, suite_path: Path, out_dir: Path, notify: Callable[[str], None] | None = None
) -> list[tuple[str, Path]]:
    """(name, path) of each dataset: paths relative to the suite file, synthetic ones generated
    into ``DIR/datasets/`` unless an identical one is already there."""
    from chimera.errors import DataError

    out: list[tuple[str, Path]] = []
    for entry in suite.datasets:
        if isinstance(entry, SynthEntry):
            if suite.command == "pgo":
                raise ConfigError(f"{suite_path}: datasets: pgo jobs take g2o files, not synth:")
            out.append((entry.synth.name, synthesize(entry.synth, out_dir / "datasets", notify)))
            continue
        p = Path(entry).expanduser()
        p = p if p.is_absolute() else (suite_path.parent / p)
        if not p.exists():
            raise DataError(f"dataset {entry!r} does not exist ({p})", suite_path)
        out.append((p.stem if p.is_file() else p.name, p.resolve()))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{suite_path}: datasets: two datasets share a name: {names}")
    return out


def synthesize(spec: SynthSpec, root: Path, notify: Callable[[str], None] | None = None) -> Path:
    """Generate ``spec`` once: a dataset whose ``chimera_synth.json`` matches is reused."""
    from chimera.datasets import generate

    target = root / spec.name
    stamp = target / "chimera_synth.json"
    if stamp.exists():
        try:
            info = json.loads(stamp.read_text())
        except (OSError, ValueError):
            info = {}
        made = (
            info.get("scene"),
            info.get("seed"),
            info.get("duration_s"),
            info.get("image_scale"),
        )
        if made == (spec.scene, spec.seed, spec.duration, spec.scale):
            return target.resolve()
    if notify is not None:
        notify(f"generating synthetic dataset {target}")
    generate(target, spec.scene, spec.duration, spec.seed, scale=spec.scale, overwrite=True)
    return target.resolve()
