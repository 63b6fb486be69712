"""Deprecated: ``python -m geomjax.cli ...`` is now ``python -m narrowpass ...`` (kept for one release).

Runs the console script as a program, never imported by the library: nothing here is an import.
"""

if __name__ == "__main__":
    import runpy
    import sys

    print("geomjax.cli is deprecated: use `python -m narrowpass ...`", file=sys.stderr)
    runpy.run_module("narrowpass", run_name="__main__", alter_sys=True)
