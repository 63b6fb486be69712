"""Side-by-side GRPO arms (the script lives in narrowpass/eval/grpo_arms.py; see its docstring).

    python bench/grpo_arms.py --arm scalar=RUN[:EVAL] --arm block=RUN[:EVAL] --out FILE.json
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from narrowpass.eval.grpo_arms import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
