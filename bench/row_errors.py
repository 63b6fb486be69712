"""Row errors of a model's answers against the canonical rows (narrowpass/eval/row_errors.py).

    python bench/row_errors.py --scenes SCENES.jsonl --answers EVAL/LABEL/scenes.jsonl --out FILE.json
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from narrowpass.eval.row_errors import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
