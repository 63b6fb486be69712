"""conf/ ships inside the wheel, and an installed copy composes every command's config
from outside the source tree; `--help` and `--cfg job` answer for every command."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from support import config_node

from geomjax.config import conf_dir
from narrowpass.cli import COMMANDS, main
from narrowpass.compose import compose

ROOT = Path(__file__).resolve().parents[2]


_SKIP_ANYWHERE = shutil.ignore_patterns(".venv", ".git", "build", "dist", "*.egg-info", "__pycache__",
                                       ".hypothesis", ".pytest_cache")
_SKIP_AT_ROOT = {"demo_out", "data", "bench"}  # top-level folders only: narrowpass/data is a package


def _skip(directory: str, names: list[str]) -> set[str]:
    skip = set(_SKIP_ANYWHERE(directory, names))
    if Path(directory) == ROOT:
        skip |= _SKIP_AT_ROOT & set(names)
    return skip


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # Build from a copy: setuptools writes build/ and *.egg-info next to the sources.
    src = out / "src"
    shutil.copytree(ROOT, src, ignore=_skip)
    result = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                             "-q", "-w", str(out), str(src)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    (path,) = out.glob("narrowpass-*.whl")
    return path


def test_the_wheel_holds_every_config_and_the_prompt_template(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {p.relative_to(ROOT / "conf").as_posix() for p in (ROOT / "conf").rglob("*")
               if p.suffix in (".yaml", ".jinja")}
    assert shipped and {f"narrowpass_conf/{n}" for n in shipped} <= names
    assert "narrowpass_conf/prompt/default.jinja" in names
    assert "geomjax/baselines/prm.py" in names and "lmpolicy/answer_scoring.py" in names


def test_an_installed_copy_composes_every_command_from_anywhere(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                    str(wheel)], check=True, capture_output=True, timeout=300)
    script = (
        "import geomjax, sys; from narrowpass.compose import compose, conf_dir\n"
        f"assert geomjax.__file__.startswith({str(target)!r}), geomjax.__file__\n"
        f"assert str(conf_dir()).startswith({str(target)!r}), conf_dir()\n"
        f"for name in {sorted({c for _, c, _ in COMMANDS.values()})!r}:\n"
        "    if (conf_dir() / f'{name}.yaml').exists(): compose(name, [], allow_missing=True)\n"
        "from lmpolicy.prompts import PromptBuilder; PromptBuilder(None)\n"
        "print('ok', conf_dir())\n")
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    result = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and result.stdout.startswith("ok"), result.stderr[-3000:]


@pytest.mark.parametrize("name", sorted(n for n, (_, c, _) in COMMANDS.items()
                                        if (conf_dir() / f"{c}.yaml").exists()))
def test_every_command_answers_help_and_cfg_job(name, capsys):
    assert main([name, "--help"]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"narrowpass {name}:") and "#" in text  # the keys' comments
    assert main([name, "--cfg", "job"]) == 0
    assert capsys.readouterr().out.strip()


def test_cfg_job_shows_overrides_and_inherited_presets(capsys):
    assert main(["verify", "input=a", "output=b", "verifier=paper", "reward.alpha=2", "--cfg", "job"]) == 0
    text = capsys.readouterr().out
    assert "collision: vertex" in text and "alpha: 2" in text and "substeps: 8" in text


def test_presets_inherit_their_defaults():
    default, paper = config_node("verifier"), compose("verify_cmd", ["verifier=paper",
                                                                                    "input=a", "output=b"]).verifier
    assert set(paper) == set(default)
    assert {k for k in default if paper[k] != default[k]} == {"collision", "cost_substeps"}
