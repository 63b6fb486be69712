"""``python -m narrowpass CMD ...`` (and ``accelerate launch -m narrowpass sft ...``): the console script."""

import sys

from narrowpass.cli import main

sys.exit(main())
