"""pass@k of a policy adapter (the script lives in narrowpass/eval/pass_at_k.py; see its docstring).

    python bench/pass_at_k.py --adapter DIR --scenes FILE --n 16 --k 1 4 16 [--engine vllm]
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from narrowpass.eval.pass_at_k import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
