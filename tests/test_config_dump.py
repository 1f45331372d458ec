"""``chimera config dump`` round trips, and typos in a config file fail with the key's name."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import BaseModel
from typer.testing import CliRunner

from chimera import pipeline_config
from chimera.cli import app, main
from chimera.config import Section
from chimera.errors import ConfigError
from chimera.pipeline_config import (
    default_pipeline_config,
    load_pipeline_config,
    missing_sections,
    pipeline_config_model,
)


def a_leaf() -> tuple[list[str], Any]:
    """The path to some scalar setting and its default (whichever stages exist today)."""
    node: BaseModel = default_pipeline_config()
    path: list[str] = []
    while isinstance(node, BaseModel):
        if not type(node).model_fields:
            pytest.skip("no stage has a config section yet")
        path.append(next(iter(type(node).model_fields)))
        node = getattr(node, path[-1])
    return path, node


def nested(path: list[str], value: Any) -> dict[str, Any]:
    return {path[0]: nested(path[1:], value)} if len(path) > 1 else {path[0]: value}


def test_dump_round_trips_to_the_defaults(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["config", "dump", str(tmp_path / "c.yaml")])
    assert res.exit_code == 0, res.output
    loaded = load_pipeline_config(tmp_path / "c.yaml")
    assert loaded == default_pipeline_config()
    stdout = CliRunner().invoke(app, ["config", "dump"]).stdout
    assert yaml.safe_load(stdout) == yaml.safe_load((tmp_path / "c.yaml").read_text())


def test_override_and_typo(tmp_path: Path) -> None:
    keys, value = a_leaf()
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(nested(keys, value)))
    assert load_pipeline_config(path) == default_pipeline_config()
    typo = [*keys[:-1], keys[-1] + "_typo"]
    path.write_text(yaml.safe_dump(nested(typo, value)))
    with pytest.raises(ConfigError, match=re.escape(".".join(typo)) + ": unknown key"):
        load_pipeline_config(path)
    path.write_text("no_such_stage: {}\n")
    with pytest.raises(ConfigError, match="no_such_stage: unknown key"):
        load_pipeline_config(path)


def test_cli_check_reports_bad_keys_as_one_line(tmp_path: Path, capsys) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("no_such_stage: {}\n")
    with pytest.raises(SystemExit) as exit_info:
        main(["config", "check", str(path)])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err
    assert "no_such_stage: unknown key" in err and "Traceback" not in err


class _NotASection:
    pass


def test_registry_skips_unwritten_stages_but_not_broken_ones(monkeypatch) -> None:
    monkeypatch.setattr(
        pipeline_config,
        "SECTIONS",
        (("later", "chimera.no_such_stage.config", "LaterConfig"),),
    )
    pipeline_config_model.cache_clear()
    try:
        assert pipeline_config_model().model_fields == {}
        assert missing_sections() == ["later (chimera.no_such_stage.config.LaterConfig)"]
        monkeypatch.setattr(pipeline_config, "SECTIONS", (("x", __name__, "_NotASection"),))
        pipeline_config_model.cache_clear()
        with pytest.raises(TypeError, match=r"not a chimera\.config\.Section"):
            pipeline_config_model()
    finally:
        monkeypatch.undo()
        pipeline_config_model.cache_clear()
    assert issubclass(pipeline_config_model(), Section)
