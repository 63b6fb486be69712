"""Deprecated: ``python -m trainer.sft_cmd ...`` is now ``python -m narrowpass sft ...`` (kept for one release).

Runs the console script as a program, never imported by the library: nothing here is an import.
"""

if __name__ == "__main__":
    import runpy
    import sys

    print("trainer.sft_cmd is deprecated: use `python -m narrowpass sft ...`", file=sys.stderr)
    sys.argv.insert(1, "sft")
    runpy.run_module("narrowpass", run_name="__main__", alter_sys=True)
