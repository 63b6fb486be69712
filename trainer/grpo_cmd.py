"""Deprecated: ``python -m trainer.grpo_cmd ...`` is now ``python -m narrowpass grpo ...`` (kept for one release).

Runs the console script as a program, never imported by the library: nothing here is an import.
"""

if __name__ == "__main__":
    import runpy
    import sys

    print("trainer.grpo_cmd is deprecated: use `python -m narrowpass grpo ...`", file=sys.stderr)
    sys.argv.insert(1, "grpo")
    runpy.run_module("narrowpass", run_name="__main__", alter_sys=True)
