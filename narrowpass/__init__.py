"""narrowpass, the application: the ``narrowpass`` command and everything only a
user-facing command needs (commands, GUI, figures, data files, the evaluation harness).

The libraries below it (``trainer``, ``rollout_workers``, ``lmpolicy``, ``geomjax``) never
import it; ``pyproject.toml``'s import-linter contract keeps it so.
"""
