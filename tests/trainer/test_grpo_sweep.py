"""``narrowpass grpo -m``: Hydra's own sweeper and launcher run the jobs, one folder each,
and the summary table lands in the sweep's root; mistakes stop it before any job starts.

Runs on tests/conftest.py's ``grpo_files`` (one-opening scenes, a tiny SFT adapter), the
inputs of tests/trainer/test_grpo.py.
"""

from __future__ import annotations

import csv
import importlib.util

import pytest
import torch

from geomjax.errors import UserError
from narrowpass.cli import main
from narrowpass.commands.grpo import cmd_grpo_multirun
from narrowpass.multirun import first_run_overrides

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:Converting a tensor with requires_grad")


@pytest.fixture(scope="module")
def files(grpo_files) -> dict:
    return grpo_files


def _args(files, out, *extra) -> list[str]:
    return [f"data={files['data']}", f"adapter={files['adapter']}", f"out={out}", "model=tiny",
            f"prompt.template={files['template']}", "prompt.system=null", "rollout.num_workers=0",
            "grpo.group_size=4", "grpo.prompts_per_step=1", "grpo.steps=1", "grpo.max_new_tokens=4",
            "grpo.threads=1", "grpo.progress=false", "grpo.mixed_precision=no", *extra]


def test_first_run_overrides():
    assert first_run_overrides(["a=1,2", "b=x", "c=range(3,5)", "+d=7,8", "e=interval(0,1)"]) == \
        ["a=1", "b=x", "c=3", "+d=7"]


def test_a_two_run_sweep_writes_two_folders_and_the_summary(files, tmp_path, capsys):
    root = tmp_path / "sweep"
    cmd_grpo_multirun(_args(files, root, "grpo.beta_kl=0.0,0.04"))
    runs = sorted(p.name for p in root.iterdir() if p.is_dir())
    assert runs == ["0", "1"]
    for run in runs:
        assert (root / run / "adapter" / "adapter_model.safetensors").is_file()
        assert (root / run / "summary.json").is_file() and (root / run / ".hydra" / "overrides.yaml").is_file()
    with (root / "summary.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["run"] for r in rows] == ["0", "1"]
    assert "grpo.beta_kl=0.0" in rows[0]["overrides"] and "grpo.beta_kl=0.04" in rows[1]["overrides"]
    assert all(r["reward"] != "" and r["kl"] != "" and r["success_rate"] != "" for r in rows)
    table = (root / "summary.md").read_text()
    assert table.startswith("| run | overrides | status | reward |") and table.count("\n") == 4
    assert "grpo sweep: 2 runs" in capsys.readouterr().out


def test_sweep_mistakes_stop_before_any_job(files, tmp_path, capsys):
    root = tmp_path / "bad"
    with pytest.raises(UserError, match="grpo.group_size=1: must be >= 2"):
        cmd_grpo_multirun(_args(files, root, "grpo.group_size=1,4"))
    assert not root.exists()
    assert main(["grpo", "-m", *_args(files, root, "grpo.bogus=1,2")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "grpo.bogus" in err and not root.exists()
    assert main(["grpo", "-m", *_args(files, root, "hydra/launcher=nosuch")]) == 2
    assert "narrowpass[sweeps]" in capsys.readouterr().err and not root.exists()


def test_narrowpass_grpo_m_goes_through_hydra(files, tmp_path):
    root = tmp_path / "cli"
    assert main(["grpo", "-m", *_args(files, root, "grpo.beta_kl=0.0,0.04")]) == 0
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == ["0", "1"]
    assert (root / "multirun.yaml").is_file() and (root / "summary.md").is_file()


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # no hydra_plugins namespace at all
        return False


@pytest.mark.skipif(not _installed("hydra_plugins.hydra_joblib_launcher"),
                    reason="hydra-joblib-launcher not installed (the sweeps extra)")
def test_the_joblib_launcher_runs_the_same_sweep(files, tmp_path):
    root = tmp_path / "joblib"
    cmd_grpo_multirun(_args(files, root, "grpo.beta_kl=0.0,0.04", "hydra/launcher=joblib",
                            "hydra.launcher.n_jobs=2"))
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == ["0", "1"]
    assert (root / "summary.md").read_text().count("\n") == 4
