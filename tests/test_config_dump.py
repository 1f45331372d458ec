"""``chimera config dump`` round trips, and typos in a config file fail with the key's name."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import BaseModel
from typer.testing import CliRunner

from chimera.cli import app, main
from chimera.errors import ConfigError
from chimera.system.config import ChimeraConfig, load_config


def a_leaf() -> tuple[list[str], Any]:
    """The path to the first scalar setting and its default."""
    node: BaseModel = ChimeraConfig()
    path: list[str] = []
    while isinstance(node, BaseModel):
        path.append(next(iter(type(node).model_fields)))
        node = getattr(node, path[-1])
    return path, node


def nested(path: list[str], value: Any) -> dict[str, Any]:
    return {path[0]: nested(path[1:], value)} if len(path) > 1 else {path[0]: value}


def test_dump_round_trips_to_the_defaults(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["config", "dump", str(tmp_path / "c.yaml")])
    assert res.exit_code == 0, res.output
    loaded = load_config(tmp_path / "c.yaml")
    assert loaded == ChimeraConfig()
    stdout = CliRunner().invoke(app, ["config", "dump"]).stdout
    assert yaml.safe_load(stdout) == yaml.safe_load((tmp_path / "c.yaml").read_text())


def test_override_and_typo(tmp_path: Path) -> None:
    keys, value = a_leaf()
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(nested(keys, value)))
    assert load_config(path) == ChimeraConfig()
    typo = [*keys[:-1], keys[-1] + "_typo"]
    path.write_text(yaml.safe_dump(nested(typo, value)))
    with pytest.raises(ConfigError, match=re.escape(".".join(typo)) + ": unknown key"):
        load_config(path)
    path.write_text("no_such_stage: {}\n")
    with pytest.raises(ConfigError, match="no_such_stage: unknown key"):
        load_config(path)


def test_cli_check_reports_bad_keys_as_one_line(tmp_path: Path, capsys) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("no_such_stage: {}\n")
    with pytest.raises(SystemExit) as exit_info:
        main(["config", "check", str(path)])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err
    assert "no_such_stage: unknown key" in err and "Traceback" not in err


def test_old_vio_pipeline_key_is_read_as_incidents(tmp_path: Path) -> None:
    path = tmp_path / "old.yaml"
    path.write_text("vio:\n  pipeline:\n    max_init_wait_s: 7.5\n")
    assert load_config(path).vio.incidents.max_init_wait_s == 7.5


def test_config_imports_no_heavy_modules() -> None:
    """The root configuration (and so ``--help``, ``config dump``) loads without GTSAM,
    OpenCV or numba: every package on its import path resolves its names lazily."""
    code = (
        "import sys, chimera.system.config\n"
        "print(' '.join(m for m in ('gtsam', 'cv2', 'numba') if m in sys.modules))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == []
